"""rosbag2 bags with the `rosbags` library, ROS-free: writing serialized messages, reading them back.

Bags are metadata version 9 (what Jazzy's rosbag2 writes), MCAP by default, so `ros2 bag info`,
`ros2 bag play`, Foxglove and RViz open them as they open any Jazzy bag. `BagWriter.flush` pushes what
is written to the file (a closed MCAP chunk, a committed sqlite3 transaction), so a writer killed
without closing leaves every flushed message on disk; `agile_nav.bag_reindex` makes such a bag whole.
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
MAX_CHUNK_SIZE = 2 ** 20  # rosbags closes an MCAP chunk at this size whatever we ask


@dataclass(frozen=True)
class QosSpec:
    """The QoS a publisher offers, in plain values (names as rclpy and rosbag2 spell them)."""

    reliability: str = "reliable"  # reliable | best_effort
    durability: str = "volatile"  # volatile | transient_local
    history: str = "keep_last"
    depth: int = 10

    def to_rosbags(self) -> Qos:
        default = QosTime(0, 0)  # 0 s means "the rmw default" (no deadline, lifespan or lease)
        return Qos(history=QosHistory[self.history.upper()], depth=self.depth,
                   reliability=QosReliability[self.reliability.upper()],
                   durability=QosDurability[self.durability.upper()], deadline=default,
                   lifespan=default, liveliness=QosLiveliness.AUTOMATIC,
                   liveliness_lease_duration=default, avoid_ros_namespace_conventions=False)


class BagWriter:
    """Serialized CDR messages into a new bag; refuses an existing path unless `overwrite`.

    chunk_size (MCAP only, bytes, at most MAX_CHUNK_SIZE): an open chunk that reaches it is closed
    and flushed to the file at once. `flush()` does the same for whatever is open.
    """

    def __init__(self, path: str | Path, storage: str = "mcap", overwrite: bool = False,
                 chunk_size: int = MAX_CHUNK_SIZE):
        if storage not in STORAGES:
            raise ValueError(f"storage {storage!r} is not one of {sorted(STORAGES)}")
        if not 1 <= chunk_size <= MAX_CHUNK_SIZE:
            raise ValueError(f"chunk_size {chunk_size} is not between 1 and {MAX_CHUNK_SIZE} bytes")
        self.path = Path(path)
        if self.path.exists():
            if not overwrite:
                raise FileExistsError(f"bag {self.path} exists already; not overwriting it "
                                      "(set overwrite to replace it)")
            shutil.rmtree(self.path) if self.path.is_dir() else self.path.unlink()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        self._writer.open()
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.chunk_size = chunk_size
        self.on_disk = 0  # messages a kill of this process can no longer lose
        self.flush()  # the MCAP header, so that even a bag killed at once is recognisably MCAP

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def add_topic(self, topic: str, msgtype: str, offered_qos: Iterable[QosSpec | Qos] = (),
                  msgdef: str | None = None) -> None:
        """msgtype as ROS spells it: `sensor_msgs/msg/PointCloud2`. Without `msgdef` (the ros2msg or
        ros2idl text a bag stores) the Jazzy type store gives it; raises KeyError for a type it does
        not know. A topic is added once (a bag of this writer holds one type per topic)."""
        if topic in self._connections:
            raise ValueError(f"topic {topic} is in the bag already")
        if msgdef is None:
            TYPESTORE.get_msgdef(msgtype)  # fail early, before the bag gets a half-made connection
            kwargs = {"typestore": TYPESTORE}
        else:
            kwargs = {"msgdef": msgdef, "rihs01": _rihs01(msgtype, msgdef)}
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, offered_qos_profiles=[q.to_rosbags() if isinstance(q, QosSpec) else q
                                                  for q in offered_qos], **kwargs)
        self.counts[topic] = 0

    def write(self, topic: str, t_ns: int, data: bytes) -> None:
        self._writer.write(self._connections[topic], int(t_ns), data)
        self.counts[topic] += 1
        storage = self._writer.storage
        if isinstance(storage, McapWriter) and storage.chunk.bio.tell() >= self.chunk_size:
            self.flush()

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    def flush(self) -> None:
        """Put every message written so far into the file (the OS has it; a SIGKILL of this process
        loses none of it): the open MCAP chunk is closed (with its message index) and the file buffer
        written, or the sqlite3 transaction committed."""
        storage = self._writer.storage if self._writer is not None else None
        if isinstance(storage, McapWriter):
            if storage.chunk.msgs:  # a chunk of schema and channel records only can wait for messages
                storage.close_chunk()
            storage.bio.flush()
        elif isinstance(storage, Sqlite3Writer):
            storage.conn.commit()
        self.on_disk = self.messages

    def abort(self) -> None:
        """Close the file without index or metadata (the bag is given up)."""
        if self._writer is not None:
            self._writer.abort()
            self._writer = None

    def close(self, ros_distro: str = "jazzy") -> None:
        """Close the bag. rosbags writes `ros_distro: rosbags` and has no setting for it; the bags say
        `ros_distro` (default jazzy, what they are written for) in metadata.yaml and in the copy of the
        metadata inside the MCAP file."""
        if self._writer is None:
            return
        line = ("ros_distro: rosbags", f"ros_distro: {ros_distro}")
        storage = getattr(self._writer, "storage", None)
        storage_close = getattr(storage, "close", None)
        if storage_close is not None:
            storage.close = lambda version, metadata: storage_close(version, metadata.replace(*line))
        self._writer.close()
        self._writer = None
        self.on_disk = self.messages
        meta = self.path / "metadata.yaml"
        if meta.exists():
            meta.write_text(meta.read_text().replace(*line))


def _rihs01(msgtype: str, msgdef: str) -> str:
    """The type hash rosbag2 stores for `msgtype`: from the Jazzy type store, else from `msgdef`."""
    try:
        return TYPESTORE.hash_rihs01(msgtype)
    except KeyError:
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(msgdef, msgtype))
        return store.hash_rihs01(msgtype)


@dataclass
class BagMessage:
    topic: str
    msgtype: str
    t_ns: int
    data: bytes

    def decode(self):
        return TYPESTORE.deserialize_cdr(self.data, self.msgtype)


def read_bag(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Every message of `topics` (all when None) in time order, still serialized; `.decode()` gives a
    rosbags message object (fields as in the .msg, numpy arrays for numeric sequences)."""
    with Reader(Path(path)) as reader:
        wanted = set(topics) if topics is not None else None
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for conn, t_ns, raw in reader.messages(connections=conns):
            yield BagMessage(conn.topic, conn.msgtype, t_ns, bytes(raw))


def bag_topics(path: str | Path) -> dict[str, tuple[str, int]]:
    """topic -> (msgtype, message count)."""
    with Reader(Path(path)) as reader:
        return {name: (info.msgtype, info.msgcount) for name, info in reader.topics.items()}


def bag_offered_qos(path: str | Path) -> dict[str, list]:
    """topic -> the offered QoS profiles stored in the metadata."""
    with Reader(Path(path)) as reader:
        return {c.topic: list(c.ext.offered_qos_profiles) for c in reader.connections}
