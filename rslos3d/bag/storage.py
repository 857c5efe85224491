"""What the direct storage readers share: a file mapped after its magic bytes, topics, message definitions."""

from __future__ import annotations

import mmap
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError

#: The line between a message definition and each definition it uses (ROS 1 bags, ros2msg schemas).
DEFINITION_SEPARATOR = "\n" + "=" * 80 + "\n"


@dataclass(frozen=True)
class StreamTopic:
    """A topic as the importer sees it (the fields of rosbags' ``TopicInfo`` it uses)."""

    msgtype: str | None
    msgcount: int


@dataclass(frozen=True)
class StreamConnection:
    """A topic's connection as the importer sees it (the fields of rosbags' ``Connection`` it uses)."""

    id: int
    topic: str
    msgtype: str


@dataclass
class Tally:
    """What a front-to-back read counted: messages per channel id and their time range (ns)."""

    counts: dict[int, int] = field(default_factory=dict)
    first_ns: int | None = None
    last_ns: int | None = None

    def add(self, channel: int, stamp_ns: int) -> None:
        self.counts[channel] = self.counts.get(channel, 0) + 1
        self.first_ns = stamp_ns if self.first_ns is None else min(self.first_ns, stamp_ns)
        self.last_ns = stamp_ns if self.last_ns is None else max(self.last_ns, stamp_ns)

    def recovered(self, path: Path, why: str) -> dict:
        """The ``import.json`` ``recovered`` entry of a storage file read up to a cut: what ends it, what was read."""
        return {"file": str(path), "why": why, "messages": sum(self.counts.values()),
                "first_s": None if self.first_ns is None else self.first_ns / 1e9,
                "last_s": None if self.last_ns is None else self.last_ns / 1e9}


@contextmanager
def mapped(path: Path, magic: bytes, what: str) -> Iterator[memoryview]:
    """The bytes of ``path`` mapped read-only (a bag of any size, paged in as read), once they start with ``magic``;
    ``InputError`` saying ``what`` was expected otherwise (e.g. "an MCAP file (starting with the MCAP magic)")."""
    try:
        handle = open(path, "rb")
    except OSError as error:
        raise InputError(path, None, f"a readable {what}", f"{type(error).__name__}: {error}") from None
    with handle:
        if path.stat().st_size < len(magic) or handle.read(len(magic)) != magic:
            raise InputError(path, None, what, "other bytes")
        data = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            yield memoryview(data)
        finally:
            with suppress(BufferError):  # views of it still held by an exception's frames: closed when collected
                data.close()


def ros2_type_name(msgtype: str) -> str:
    """``sensor_msgs/Image`` -> ``sensor_msgs/msg/Image`` (rosbags' type names); names with ``/msg/`` unchanged."""
    package, _, name = msgtype.partition("/")
    return msgtype if "/msg/" in msgtype or not name else f"{package}/msg/{name}"


def register_definition(typestore, msgtype: str, text: str, path: Path, topic: str) -> None:
    """Registers ``msgtype`` and the types its definition ``text`` carries (``MSG: pkg/Name`` sections) with
    rosbags' ``typestore`` unless it knows them; ``InputError`` naming the topic for a definition it cannot parse."""
    if msgtype in typestore.types or not text:
        return
    from rosbags.typesys import get_types_from_msg

    try:
        parts = text.split(DEFINITION_SEPARATOR)
        types = dict(get_types_from_msg(parts[0], msgtype))
        for part in parts[1:]:
            header, _, body = part.partition("\n")
            types.update(get_types_from_msg(body, ros2_type_name(header.removeprefix("MSG: ").strip())))
        typestore.register(types)
    except Exception as error:  # rosbags' parser raises its own types for a malformed definition
        raise InputError(path, topic, f"a message definition rosbags can parse for {msgtype}",
                         f"{type(error).__name__}: {error}") from None


def decompress(path: Path, compression: str, data: memoryview, where: str, allowed: tuple[str, ...],
               partial: bool = False) -> bytes:
    """A chunk's records from its ``compression`` ("" or "none", "lz4", "zstd", "bz2", of those ``allowed``).

    ``partial``: the data is cut (a file cut short): as much as decodes, b"" where nothing does. A whole chunk that
    does not decode is an ``InputError`` naming ``where``.
    """
    if compression not in allowed:
        raise InputError(path, where, f"a chunk compression of {allowed}", compression)
    try:
        if compression in ("", "none"):
            return bytes(data)
        if compression == "lz4":
            import lz4.frame

            return lz4.frame.LZ4FrameDecompressor().decompress(bytes(data))
        if compression == "zstd":
            from backports import zstd  # rosbags' own zstd (the standard library's from Python 3.14)

            return zstd.ZstdDecompressor().decompress(bytes(data)) if partial else zstd.decompress(bytes(data))
        import bz2

        return bz2.BZ2Decompressor().decompress(bytes(data)) if partial else bz2.decompress(bytes(data))
    except Exception as error:  # the codecs raise their own types for corrupt input
        if partial:
            return b""
        raise InputError(path, where, f"a {compression} stream that decompresses",
                         f"{type(error).__name__}: {error}") from None
