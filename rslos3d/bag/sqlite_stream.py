"""ROS 2 sqlite3 storage read without its ``metadata.yaml``: a recording whose recorder died before writing it.

rosbag2 writes ``metadata.yaml`` when a recording closes; a crash leaves the ``.db3`` files alone
(or with a ``metadata.yaml`` of an earlier split), which rosbags refuses. The storage itself holds
everything needed: the ``topics`` table (name, type, serialization format), the ``messages``
table (topic, recording time, CDR bytes) and, from rosbag2 Iron on, ``message_definitions`` (types
rosbags does not know are registered from it). ``Sqlite3StreamReader`` reads those tables directly, with
the reader interface the importer uses; ``why`` says why the metadata was not used.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from pathlib import Path

from ..errors import InputError
from .storage import StreamConnection, StreamTopic, register_definition


class Sqlite3StreamReader:
    """The ``.db3`` files of a ROS 2 bag folder, in name order, read through SQLite with no ``metadata.yaml``.

    ``topics``, ``connections``, ``messages`` and ``deserialize`` as the importer uses rosbags' reader;
    messages come in recording-time order within each file (the ``messages`` table's timestamp index).
    """

    def __init__(self, paths: list[Path], why: str):
        from rosbags.typesys import Stores, get_typestore

        self.paths = [Path(p) for p in paths]
        self.typestore = get_typestore(Stores.LATEST)
        self.why = why
        self._files: list[tuple[Path, dict[int, StreamConnection]]] = []
        by_topic: dict[str, StreamConnection] = {}
        counts: dict[str, int] = {}
        for path in self.paths:
            with self._connect(path) as db:
                try:
                    rows = db.execute("SELECT id, name, type, serialization_format FROM topics").fetchall()
                    tallies = dict(db.execute("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id").fetchall())
                    tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
                    definitions = dict(db.execute(  # rosbag2 from Iron on: each type's definition (ros2msg)
                        "SELECT topic_type, encoded_message_definition FROM message_definitions "
                        "WHERE encoding = 'ros2msg'").fetchall()) if "message_definitions" in tables else {}
                except (sqlite3.Error, UnicodeDecodeError) as error:  # corrupt pages, undecodable text
                    raise InputError(path, None, "a rosbag2 sqlite3 storage file (topics and messages tables)",
                                     f"{type(error).__name__}: {error}") from None
            ids: dict[int, StreamConnection] = {}
            for topic_id, name, msgtype, serialization in rows:
                if not (isinstance(name, str) and isinstance(msgtype, str)):
                    raise InputError(path, "topics", "topic names and types as text", (name, msgtype))
                if serialization != "cdr":
                    raise InputError(path, name, "cdr-serialised ROS 2 messages", serialization)
                if name not in by_topic and isinstance(definitions.get(msgtype), str):
                    register_definition(self.typestore, msgtype, definitions[msgtype], path, name)
                connection = by_topic.setdefault(name, StreamConnection(len(by_topic), name, msgtype))
                ids[topic_id] = connection
                counts[name] = counts.get(name, 0) + int(tallies.get(topic_id, 0))
            self._files.append((path, ids))
        self.connections = list(by_topic.values())
        self.topics = {c.topic: StreamTopic(c.msgtype, counts.get(c.topic, 0)) for c in self.connections}

    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        try:  # read-only: a recovered recording is never modified
            return sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        except sqlite3.Error as error:
            raise InputError(path, None, "a readable SQLite file", f"{type(error).__name__}: {error}") from None

    @property
    def recovery(self) -> list[dict]:
        """Nothing is cut from an sqlite3 storage file (SQLite commits whole transactions): always []."""
        return []

    def messages(self, connections: list[StreamConnection]) -> Iterator[tuple[StreamConnection, int, bytes]]:
        """(connection, recording time ns, CDR bytes) of ``connections``, file by file, in time order."""
        wanted = {c.id for c in connections}
        for path, ids in self._files:
            topic_ids = [topic_id for topic_id, c in ids.items() if c.id in wanted]
            if not topic_ids:
                continue
            with self._connect(path) as db:
                marks = ", ".join("?" * len(topic_ids))
                try:
                    cursor = db.execute(f"SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({marks}) "
                                        "ORDER BY timestamp, id", topic_ids)
                    for topic_id, stamp, data in cursor:
                        if not isinstance(stamp, int) or not isinstance(data, bytes):
                            raise InputError(path, "messages", "integer timestamps and blob data",
                                             (type(stamp).__name__, type(data).__name__))
                        yield ids[topic_id], stamp, data
                except (sqlite3.Error, UnicodeDecodeError) as error:
                    raise InputError(path, "messages", "a readable messages table",
                                     f"{type(error).__name__}: {error}") from None

    def deserialize(self, raw: bytes, msgtype: str) -> object:
        return self.typestore.deserialize_cdr(raw, msgtype)

    def close(self) -> None:
        pass
