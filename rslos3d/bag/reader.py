"""Reading: opening a bag (rosbags, or its storage read directly where rosbags refuses what a crash left),
its topics, its messages in bag order, and the topic checks."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path

from ..errors import InputError
from .decode import stamp_ns
from .mcap_stream import McapStreamReader
from .ros1_stream import Ros1StreamReader
from .sqlite_stream import Sqlite3StreamReader
from .topics import (
    COMPRESSED_TYPE,
    IMAGE_TYPE,
    INFO_TYPE,
    JOINTS_TYPE,
    STRING_TYPE,
    TF_TYPES,
    BagImportConfig,
    describe_topics,
)


def bag_location(path: str | Path) -> Path:
    """The path to open: a ROS 1 ``.bag`` file, a ROS 2 bag folder (a storage file inside one opens the folder) or a
    plain ``.mcap`` file (no ``metadata.yaml`` beside it, as Foxglove and the mcap CLI write them)."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, None, "an existing ROS 1 .bag file, ROS 2 bag folder or .mcap file",
                         "no such file or folder")
    if path.is_file() and path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    if path.is_file() and path.suffix not in (".bag", ".mcap"):
        raise InputError(path, None, "a ROS 1 bag named *.bag, a ROS 2 bag folder with metadata.yaml, or an .mcap "
                         "file", f"a {path.suffix or 'suffixless'} file")
    return path


@contextmanager
def open_bag(path: str | Path) -> Iterator[object]:
    """An open reader of ``path`` with rosbags' reader interface (``topics``, ``connections``, ``messages``,
    ``deserialize``): rosbags' ``AnyReader`` for whole bags; where rosbags cannot open what a crash left, the storage
    read directly: a plain ``.mcap`` file or an MCAP folder front to back (``McapStreamReader``), a ROS 1 bag without
    its index record by record (``Ros1StreamReader``), a ROS 2 sqlite3 folder whose metadata.yaml is missing or stale
    through its tables (``Sqlite3StreamReader``). Their ``recovery`` says what was cut, ``why`` why rosbags was not
    used. Every failure is an ``InputError`` naming the bag."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    location = bag_location(path)
    mcaps = sorted(location.glob("*.mcap")) if location.is_dir() else [location] if location.suffix == ".mcap" else []
    db3s = sorted(location.glob("*.db3")) if location.is_dir() else []
    reader, refused = None, None
    why = _stale_metadata(location, mcaps + db3s) if location.is_dir() else None
    if why is None and (location.is_dir() or location.suffix == ".bag"):
        try:
            # The typestore serves old ROS 2 bags without embedded message definitions.
            reader = AnyReader([location], default_typestore=get_typestore(Stores.LATEST))
            reader.open()
        except Exception as error:  # rosbags raises many types for an unreadable bag; all mean the same here
            reader, why = None, f"rosbags cannot open the bag ({type(error).__name__}: {error})"
            refused = InputError(path, None, "a bag rosbags can open (ROS 1 .bag, ROS 2 sqlite3 or MCAP folder)",
                                 f"{type(error).__name__}: {error}")
    if reader is None:  # the storage read directly: what a crash left, or a plain .mcap file
        if location.suffix == ".bag":  # no index (the recorder did not close the bag): record by record
            reader = Ros1StreamReader(location, why)
        elif mcaps:
            reader = McapStreamReader(mcaps, why)
        elif db3s:
            reader = Sqlite3StreamReader(db3s, why)
        if refused is not None and (reader is None or (location.suffix == ".bag" and not reader.connections)):
            raise refused  # nothing to read there either: rosbags' reason is the one to see
    try:
        yield reader
    finally:
        with suppress(Exception):
            reader.close()


def _stale_metadata(folder: Path, storage: list[Path]) -> str | None:
    """Why a ROS 2 bag folder's ``metadata.yaml`` cannot be trusted (missing, unreadable, or not listing every
    storage file beside it: a crash before the recorder rewrote it), or None when it can."""
    import yaml

    if not storage:
        return None
    metadata = folder / "metadata.yaml"
    if not metadata.is_file():
        return "no metadata.yaml (the recorder did not close the bag)"
    try:
        info = yaml.safe_load(metadata.read_text())["rosbag2_bagfile_information"]
        listed = {Path(p).name for p in info["relative_file_paths"]}
    except Exception:  # rosbags will say what is wrong with it
        return None
    missing = sorted(p.name for p in storage if p.name not in listed)
    if missing:
        return f"metadata.yaml is stale: it does not list {', '.join(missing)}"
    return None


def recovery(reader: object) -> list[dict]:
    """What a reader recovered from storage files cut short (``McapStreamReader.recovery``); [] for whole bags."""
    return list(getattr(reader, "recovery", []))


def reader_topics(reader: object) -> dict[str, tuple[str | None, int]]:
    """Every topic of an open reader (``open_bag``) to (message type, message count)."""
    return {name: (info.msgtype, int(info.msgcount)) for name, info in reader.topics.items()}


def bag_topics(path: str | Path) -> dict[str, tuple[str | None, int]]:
    """Every topic of the bag at ``path`` to (message type, message count)."""
    with open_bag(path) as reader:
        return reader_topics(reader)


def messages(reader: object, topics: Sequence[str], path: Path) -> Iterator[tuple[str, int, object, str]]:
    """(topic, bag time ns, message, type) of ``topics`` in bag order; rosbags' errors become ``InputError``."""
    connections = [c for c in reader.connections if c.topic in topics]
    if not connections:  # rosbags reads every topic when given none
        return
    iterator = reader.messages(connections=connections)
    while True:
        try:
            connection, bag_ns, raw = next(iterator)
        except StopIteration:
            return
        except InputError:  # the direct storage readers name the file and record themselves
            raise
        except Exception as error:  # a truncated or corrupt storage file
            raise InputError(path, ", ".join(topics), "messages rosbags can read",
                             f"{type(error).__name__}: {error}") from None
        try:
            message = reader.deserialize(raw, connection.msgtype)
        except Exception as error:
            raise InputError(path, connection.topic, f"{connection.msgtype} messages rosbags can deserialise",
                             f"{type(error).__name__}: {error}") from None
        yield connection.topic, int(bag_ns), message, connection.msgtype


def _check_type(path: Path, available: Mapping[str, tuple[str | None, int]], topic: str, role: str,
                types: Sequence[str], required: bool = True) -> bool:
    if topic not in available:
        if required:
            raise InputError(path, f"--{role}-topic", f"a {' or '.join(types)} topic of the bag; the bag has "
                             f"{describe_topics(available)}", topic)
        return False
    msgtype = available[topic][0]
    if msgtype not in types:
        raise InputError(path, f"--{role}-topic", f"a topic of type {' or '.join(types)}", f"{topic} of type {msgtype}")
    return True


def check_topics(bag: str | Path, available: Mapping[str, tuple[str | None, int]],
                 config: BagImportConfig) -> dict[str, bool]:
    """Checks that the bag has ``config``'s topics with the right types; returns topic to present.

    rgb, depth and joints are required, CameraInfo unless a camera file is given; tf, tf_static
    and robot_description are optional. A missing required topic raises ``InputError`` listing the
    bag's topics.
    """
    bag, topics = Path(bag), config.topics
    present = {
        topics.rgb: _check_type(bag, available, topics.rgb, "rgb", (IMAGE_TYPE, COMPRESSED_TYPE)),
        topics.depth: _check_type(bag, available, topics.depth, "depth", (IMAGE_TYPE, COMPRESSED_TYPE)),
        topics.joints: _check_type(bag, available, topics.joints, "joints", (JOINTS_TYPE,)),
    }
    if config.camera_file is None:
        present[topics.info] = _check_type(bag, available, topics.info, "info", (INFO_TYPE,))
    for topic in (topics.tf, topics.tf_static):
        present[topic] = _check_type(bag, available, topic, topic.strip("/"), TF_TYPES, required=False)
    present[topics.robot_description] = _check_type(bag, available, topics.robot_description, "robot-description",
                                                    (STRING_TYPE,), required=False)
    return present


def header_stamp(message: object, bag_ns: int, zero_counts: Counter, topic: str) -> int:
    """The header stamp (ns) of ``message``, or its recording time ``bag_ns`` if it is zero (counted per topic)."""
    # Some publishers leave header stamps at zero; their recording time is the only clock left.
    stamp = stamp_ns(message.header)
    if stamp == 0:
        zero_counts[topic] += 1
        return bag_ns
    return stamp
