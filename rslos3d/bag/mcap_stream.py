"""MCAP read front to back, record by record: plain ``.mcap`` files and recordings cut off by a crash.

MCAP (https://mcap.dev/spec) is a sequence of records, most messages inside (optionally
compressed) chunks; the index at the end only speeds up reading. ``scan_mcap`` walks the
records from the start without the index, so a file whose end is missing (a crash, a full disk,
a pulled cable) still yields every message before the cut, including the complete messages of a
chunk the cut went through (its compressed stream is decoded as far as it goes), the way
``mcap recover`` does. What was lost is said in ``McapScan.recovery``.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from .storage import StreamConnection, StreamTopic, Tally, decompress, mapped, register_definition

MAGIC = b"\x89MCAP0\r\n"
#: Record opcodes read (the spec's others, indexes and attachments, are skipped).
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
#: Chunk compressions read: none, and the two the MCAP spec names.
COMPRESSIONS = ("", "lz4", "zstd")
_RECORD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<HIQQ")
_CHUNK = struct.Struct("<QQQI")


@dataclass(frozen=True)
class McapChannel:
    """A channel: its topic, message encoding (``cdr`` for ROS 2) and schema (message type name, encoding, text)."""

    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes


@dataclass
class McapScan:
    """What a front-to-back read found: channels, message counts per channel, and whether the file was whole."""

    path: Path
    channels: dict[int, McapChannel] = field(default_factory=dict)
    tally: Tally = field(default_factory=Tally)
    complete: bool = True
    """The file ended as MCAP files end (a footer and the closing magic)."""
    recovery: str | None = None
    """Where the file is not complete: where the readable part ends and what was cut."""


class _Cut(Exception):
    """The data ends inside a record (a truncated file or chunk)."""


def scan_mcap(path: str | Path) -> McapScan:
    """Reads ``path`` front to back (channels, message counts and time range); ``InputError`` when it is no MCAP."""
    scan = McapScan(Path(path))
    for channel_id, log_ns, _ in _walk(scan):
        scan.tally.add(channel_id, log_ns)
    return scan


def mcap_messages(path: str | Path, channel_ids: set[int]) -> Iterator[tuple[int, int, bytes]]:
    """(channel id, log time ns, serialised message) of ``channel_ids`` in file order, up to the cut if any."""
    yield from _walk(McapScan(Path(path)), channel_ids)


def _walk(scan: McapScan, wanted: set[int] | None = None) -> Iterator[tuple[int, int, bytes]]:
    with mapped(scan.path, MAGIC, "an MCAP file (starting with the MCAP magic bytes)") as data:
        yield from _records(scan, data, len(MAGIC), wanted)


def _records(scan: McapScan, data: memoryview, pos: int, wanted: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
    schemas: dict[int, tuple[str, str, bytes]] = {}
    ended = False
    while pos < len(data):
        if len(data) - pos < _RECORD.size:
            if bytes(data[pos:]) == MAGIC[: len(data) - pos]:
                break  # a cut inside the closing magic: nothing is missing but the magic
            scan.complete, scan.recovery = False, f"cut {len(data) - pos} bytes into a record header at byte {pos}"
            return
        opcode, length = _RECORD.unpack_from(data, pos)
        body_start, body_end = pos + _RECORD.size, pos + _RECORD.size + length
        if body_end > len(data):
            scan.complete = False
            if opcode == OP_CHUNK:
                recovered = yield from _partial_chunk(scan, schemas, data[body_start:], wanted)
                scan.recovery = (f"cut at byte {len(data)}, inside a chunk that ends at byte {body_end}: {recovered} "
                                 "complete messages of that chunk recovered, the rest of the file lost")
            else:
                scan.recovery = f"cut inside a record (opcode 0x{opcode:02x}) at byte {pos}: the rest of the file lost"
            return
        body = data[body_start:body_end]
        if opcode == OP_CHUNK:
            try:
                records = _chunk_records(scan.path, body, pos)
            except (_Cut, struct.error, UnicodeDecodeError):
                raise InputError(scan.path, f"chunk at byte {pos}", "a well-formed MCAP chunk record",
                                 "malformed fields") from None
            yield from _inner(scan, schemas, records, wanted, pos)
        elif opcode in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
            yield from _inner(scan, schemas, data[pos:body_end], wanted, pos)
        elif opcode == OP_FOOTER:
            ended = True
        pos = body_end
        if ended and bytes(data[pos:pos + len(MAGIC)]) == MAGIC:
            return
    if not ended:
        scan.complete = False
        scan.recovery = scan.recovery or f"no footer: the file ends after byte {pos} (the summary and index were lost)"


def _inner(scan: McapScan, schemas: dict, records: memoryview, wanted: set[int] | None, where: int,
           partial: bool = False) -> Iterator[tuple[int, int, bytes]]:
    """The schema, channel and message records of ``records``; stops at an incomplete last one when ``partial``."""
    pos = 0
    while pos < len(records):
        if len(records) - pos < _RECORD.size:
            if partial:
                return
            raise InputError(scan.path, f"record at byte {where}", "whole records inside a chunk", "a cut record")
        opcode, length = _RECORD.unpack_from(records, pos)
        end = pos + _RECORD.size + length
        if end > len(records):
            if partial:
                return
            raise InputError(scan.path, f"record at byte {where}", "whole records inside a chunk", "a cut record")
        body = records[pos + _RECORD.size:end]
        try:
            if opcode == OP_SCHEMA:
                schema_id, = struct.unpack_from("<H", body, 0)
                name, at = _string(body, 2)
                encoding, at = _string(body, at)
                size, = struct.unpack_from("<I", body, at)
                schemas[schema_id] = (name, encoding, bytes(body[at + 4:at + 4 + size]))
            elif opcode == OP_CHANNEL:
                channel_id, schema_id = struct.unpack_from("<HH", body, 0)
                topic, at = _string(body, 4)
                encoding, at = _string(body, at)
                name, schema_encoding, schema_data = schemas.get(schema_id, ("", "", b""))
                scan.channels[channel_id] = McapChannel(channel_id, topic, encoding, name, schema_encoding, schema_data)
            elif opcode == OP_MESSAGE:
                channel_id, _, log_ns, _ = _MESSAGE.unpack_from(body, 0)
                if channel_id in scan.channels and (wanted is None or channel_id in wanted):
                    yield channel_id, log_ns, bytes(body[_MESSAGE.size:])
        except (struct.error, UnicodeDecodeError, _Cut):
            if partial:
                return
            raise InputError(scan.path, f"record at byte {where}", f"a well-formed MCAP record (opcode 0x{opcode:02x})",
                             "malformed fields") from None
        pos = end


def _chunk_records(path: Path, body: memoryview, where: int) -> memoryview:
    """The decompressed records of a whole chunk record (its CRC checked where it has one)."""
    _, _, uncompressed_size, crc = _CHUNK.unpack_from(body, 0)
    compression, at = _string(body, _CHUNK.size)
    if len(body) < at + 8:
        raise _Cut
    size, = struct.unpack_from("<Q", body, at)
    compressed = body[at + 8:at + 8 + size]
    records = decompress(path, compression, compressed, f"chunk at byte {where}", COMPRESSIONS)
    if len(records) != uncompressed_size or (crc and zlib.crc32(records) != crc):
        raise InputError(path, f"chunk at byte {where}", "records matching the chunk's size and CRC",
                         f"{len(records)} bytes, CRC {'ok' if not crc or zlib.crc32(records) == crc else 'wrong'}")
    return memoryview(records)


def _partial_chunk(scan: McapScan, schemas: dict, body: memoryview, wanted: set[int] | None):
    """The complete messages at the start of a cut chunk; returns how many."""
    count = 0
    try:
        _, _, _, _ = _CHUNK.unpack_from(body, 0)
        compression, at = _string(body, _CHUNK.size)
        at += 8  # the records' length: the cut makes it an upper bound
    except (struct.error, _Cut, UnicodeDecodeError):
        return 0
    if at > len(body) or compression not in COMPRESSIONS:
        return 0
    records = decompress(scan.path, compression, body[at:], "a cut chunk", COMPRESSIONS, partial=True)
    for item in _inner(scan, schemas, memoryview(records), wanted, -1, partial=True):
        count += 1
        yield item
    return count


def _string(buffer: memoryview, at: int) -> tuple[str, int]:
    if len(buffer) < at + 4:
        raise _Cut
    size, = struct.unpack_from("<I", buffer, at)
    if len(buffer) < at + 4 + size:
        raise _Cut
    return bytes(buffer[at + 4:at + 4 + size]).decode("utf-8"), at + 4 + size


# ---------------------------------------------------------------------------------------------- the reader


class McapStreamReader:
    """An MCAP file (or the storage files of a ROS 2 bag folder, in order) read front to back, with rosbags'
    reader interface as the importer uses it: ``topics``, ``connections``, ``messages``, ``deserialize``.

    Messages come in file order (the recording order of ``ros2 bag record`` and rosbags' writer). ROS 2
    messages (``cdr`` channels) are deserialised with rosbags' type store; a type it does not know is
    registered from the channel's ``ros2msg`` schema. ``recovery`` says, per file cut short, what was read.
    """

    def __init__(self, paths: list[Path], why: str | None = None):
        from rosbags.typesys import Stores, get_typestore

        self.paths = [Path(p) for p in paths]
        self.why = why  # why the files are read directly (a ROS 2 folder's metadata.yaml missing or stale), or None
        self.typestore = get_typestore(Stores.LATEST)
        self.scans = [scan_mcap(p) for p in self.paths]
        self._ids: dict[tuple[int, int], int] = {}  # (file index, channel id) -> connection id
        by_topic: dict[str, StreamConnection] = {}
        counts: dict[str, int] = {}
        for index, scan in enumerate(self.scans):
            for channel in scan.channels.values():
                connection = by_topic.get(channel.topic)
                if connection is None:
                    connection = by_topic[channel.topic] = StreamConnection(len(by_topic), channel.topic,
                                                                          channel.schema_name)
                    self._register(scan.path, channel)
                self._ids[(index, channel.id)] = connection.id
                counts[channel.topic] = counts.get(channel.topic, 0) + scan.tally.counts.get(channel.id, 0)
        self.connections = list(by_topic.values())
        self.topics = {c.topic: StreamTopic(c.msgtype, counts[c.topic]) for c in self.connections}

    @property
    def recovery(self) -> list[dict]:
        """Per storage file cut short: its path, what ends it, messages read and their time range (s)."""
        return [s.tally.recovered(s.path, s.recovery) for s in self.scans if not s.complete]

    def _register(self, path: Path, channel: McapChannel) -> None:
        if channel.message_encoding == "cdr" and channel.schema_encoding == "ros2msg":
            try:
                text = channel.schema_data.decode("utf-8")
            except UnicodeDecodeError:
                raise InputError(path, channel.topic, "a UTF-8 ros2msg schema", "undecodable bytes") from None
            register_definition(self.typestore, channel.schema_name, text, path, channel.topic)

    def messages(self, connections: list[StreamConnection]) -> Iterator[tuple[StreamConnection, int, bytes]]:
        """(connection, log time ns, serialised message) of ``connections``, file by file in file order."""
        by_id = {c.id: c for c in connections}
        for index, path in enumerate(self.paths):
            wanted = {channel for (i, channel), cid in self._ids.items() if i == index and cid in by_id}
            if not wanted:
                continue
            channels = self.scans[index].channels
            for channel, log_ns, data in mcap_messages(path, wanted):
                connection = by_id[self._ids[(index, channel)]]
                if channels[channel].message_encoding != "cdr":
                    raise InputError(path, connection.topic, "cdr-encoded ROS 2 messages",
                                     channels[channel].message_encoding)
                yield connection, log_ns, data

    def deserialize(self, raw: bytes, msgtype: str) -> object:
        return self.typestore.deserialize_cdr(raw, msgtype)

    def close(self) -> None:
        pass
