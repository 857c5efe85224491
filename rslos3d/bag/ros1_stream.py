"""ROS 1 bags without their index, read front to back: what ``rosbag reindex`` does, in memory.

A ROS 1 bag (format 2.0) writes its index (connection records and chunk infos) at the end when it
closes; a recording cut short by a crash has chunks but no index, and rosbags refuses it ("Bag
index looks damaged"). Every chunk carries the connection records of the topics first written in
it, so walking the records from the start recovers connections and messages, including the
complete messages of the chunk the cut went through (uncompressed, bz2 or lz4 chunks decoded as far
as they go). ``Ros1StreamReader`` has the reader interface the importer uses; ``recovery`` says
where the readable part ends.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from .storage import StreamConnection, StreamTopic, Tally, decompress, mapped, register_definition, ros2_type_name

MAGIC = b"#ROSBAG V2.0\n"
OP_MESSAGE, OP_BAG_HEADER, OP_CHUNK, OP_CONNECTION = 0x02, 0x03, 0x05, 0x07
COMPRESSIONS = ("none", "bz2", "lz4")


class _Cut(Exception):
    """The data ends inside a record."""


@dataclass
class Ros1Scan:
    """Connections (id -> topic, type, message definition), message counts, and whether the bag was closed."""

    path: Path
    connections: dict[int, tuple[str, str, str]] = field(default_factory=dict)
    tally: Tally = field(default_factory=Tally)
    indexed: bool = False
    recovery: str | None = None


def _fields(header: memoryview) -> dict[str, bytes]:
    fields, at = {}, 0
    while at < len(header):
        if len(header) - at < 4:
            raise _Cut
        size, = struct.unpack_from("<I", header, at)
        if at + 4 + size > len(header):
            raise _Cut
        name, sep, value = bytes(header[at + 4:at + 4 + size]).partition(b"=")
        if not sep:
            raise ValueError("a header field without '='")
        fields[name.decode("ascii")] = value
        at += 4 + size
    return fields


def _record(data: memoryview, at: int) -> tuple[dict[str, bytes], memoryview, int]:
    """(header fields, data, end) of the record at ``at``; ``_Cut`` where the data ends inside it."""
    if len(data) - at < 4:
        raise _Cut
    header_size, = struct.unpack_from("<I", data, at)
    if at + 8 + header_size > len(data):
        raise _Cut
    fields = _fields(data[at + 4:at + 4 + header_size])
    data_size, = struct.unpack_from("<I", data, at + 4 + header_size)
    start = at + 8 + header_size
    if start + data_size > len(data):
        raise _Cut
    return fields, data[start:start + data_size], start + data_size


def _walk(scan: Ros1Scan, wanted: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
    path = scan.path
    with mapped(path, MAGIC, "a ROS 1 bag (format 2.0, starting with '#ROSBAG V2.0')") as view:
        at = len(MAGIC)
        while at < len(view):
            try:
                fields, body, end = _record(view, at)
            except _Cut:
                yield from _cut_chunk(scan, view, at, wanted)
                return
            except (ValueError, UnicodeDecodeError, struct.error):
                raise InputError(path, f"record at byte {at}", "a well-formed ROS 1 bag record",
                                 "a malformed header") from None
            op = fields.get("op", b"\0")[0]
            if op == OP_BAG_HEADER:
                scan.indexed = struct.unpack("<Q", fields.get("index_pos", b"\0" * 8)[:8].ljust(8, b"\0"))[0] > 0
            elif op == OP_CHUNK:
                records = _decompress(path, fields, body, at, partial=False)
                yield from _inner(scan, memoryview(records), wanted, at, partial=False)
            elif op in (OP_CONNECTION, OP_MESSAGE):
                yield from _inner(scan, view[at:end], wanted, at, partial=False)
            at = end


def _cut_chunk(scan: Ros1Scan, view: memoryview, at: int, wanted: set[int] | None):
    """The complete records at the start of a record the file's end cuts (a chunk: decoded as far as it goes)."""
    scan.recovery = f"cut inside a record at byte {at} of {len(view)}: the rest of the file lost"
    try:
        header_size, = struct.unpack_from("<I", view, at)
        fields = _fields(view[at + 4:at + 4 + header_size])
    except (_Cut, ValueError, UnicodeDecodeError, struct.error):
        return
    if fields.get("op", b"\0")[0] != OP_CHUNK:
        return
    start = at + 8 + header_size
    records = _decompress(scan.path, fields, view[start:], at, partial=True)
    recovered = 0
    for item in _inner(scan, memoryview(records), wanted, at, partial=True):
        recovered += 1
        yield item
    scan.recovery = (f"cut inside a chunk at byte {len(view)}: {recovered} complete messages of that chunk "
                     "recovered, the rest of the file lost")


def _decompress(path: Path, fields: dict, body: memoryview, at: int, partial: bool) -> bytes:
    compression = fields.get("compression", b"none").decode("ascii", "replace")
    return decompress(path, compression, body, f"chunk at byte {at}", COMPRESSIONS, partial)


def _inner(scan: Ros1Scan, records: memoryview, wanted: set[int] | None, where: int,
           partial: bool) -> Iterator[tuple[int, int, bytes]]:
    at = 0
    while at < len(records):
        try:
            fields, body, end = _record(records, at)
            op = fields.get("op", b"\0")[0]
            if op == OP_CONNECTION:
                conn, = struct.unpack("<I", fields["conn"])
                header = _fields(body)
                msgtype = header["type"].decode("utf-8")
                scan.connections.setdefault(conn, (fields["topic"].decode("utf-8"), ros2_type_name(msgtype),
                                                   header.get("message_definition", b"").decode("utf-8")))
            elif op == OP_MESSAGE:
                conn, = struct.unpack("<I", fields["conn"])
                sec, nsec = struct.unpack("<II", fields["time"])
                if conn in scan.connections and (wanted is None or conn in wanted):
                    yield conn, sec * 10**9 + nsec, bytes(body)
        except _Cut:
            if partial:
                return
            raise InputError(scan.path, f"chunk at byte {where}", "whole records inside a chunk",
                             "a cut record") from None
        except (KeyError, ValueError, UnicodeDecodeError, struct.error):
            if partial:
                return
            raise InputError(scan.path, f"chunk at byte {where}", "well-formed connection and message records",
                             "malformed fields") from None
        at = end


class Ros1StreamReader:
    """A ROS 1 bag read front to back (no index needed), with the reader interface the importer uses."""

    def __init__(self, path: Path, why: str | None = None):
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        self.why = why
        self.typestore = get_typestore(Stores.ROS1_NOETIC)
        self.scan = Ros1Scan(self.path)
        for conn, stamp_ns, _ in _walk(self.scan, None):
            self.scan.tally.add(conn, stamp_ns)
        by_topic: dict[str, StreamConnection] = {}
        self._conn: dict[int, StreamConnection] = {}
        counts: dict[str, int] = {}
        for conn, (topic, msgtype, definition) in self.scan.connections.items():
            connection = by_topic.get(topic)
            if connection is None:
                connection = by_topic[topic] = StreamConnection(len(by_topic), topic, msgtype)
                register_definition(self.typestore, msgtype, definition, self.path, topic)
            self._conn[conn] = connection
            counts[topic] = counts.get(topic, 0) + self.scan.tally.counts.get(conn, 0)
        self.connections = list(by_topic.values())
        self.topics = {c.topic: StreamTopic(c.msgtype, counts[c.topic]) for c in self.connections}

    @property
    def recovery(self) -> list[dict]:
        if self.scan.recovery is None and self.scan.indexed:
            return []
        why = self.scan.recovery or "no index (the recorder did not close the bag)"
        return [self.scan.tally.recovered(self.path, why)]

    def messages(self, connections: list[StreamConnection]) -> Iterator[tuple[StreamConnection, int, bytes]]:
        ids = {c.id for c in connections}
        wanted = {conn for conn, c in self._conn.items() if c.id in ids}
        for conn, stamp, data in _walk(Ros1Scan(self.path, dict(self.scan.connections)), wanted):
            yield self._conn[conn], stamp, data

    def deserialize(self, raw: bytes, msgtype: str) -> object:
        return self.typestore.deserialize_ros1(raw, msgtype)

    def close(self) -> None:
        pass
