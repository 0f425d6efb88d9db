"""rosbag2 bags with the `rosbags` library, ROS-free: writing serialized messages, reading them back.

Bags are metadata version 9 (what Jazzy's rosbag2 writes), MCAP by default, so `ros2 bag info`,
`ros2 bag play`, Foxglove and RViz open them as they open any Jazzy bag.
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
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}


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
    """Serialized CDR messages into a new bag; refuses an existing path unless `overwrite`."""

    def __init__(self, path: str | Path, storage: str = "mcap", overwrite: bool = False):
        if storage not in STORAGES:
            raise ValueError(f"storage {storage!r} is not one of {sorted(STORAGES)}")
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

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def add_topic(self, topic: str, msgtype: str, offered_qos: Iterable[QosSpec] = ()) -> None:
        """msgtype as ROS spells it: `sensor_msgs/msg/PointCloud2`. Raises KeyError for a type the
        Jazzy type store does not know."""
        TYPESTORE.get_msgdef(msgtype)  # fail early, before the bag gets a half-made connection
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=TYPESTORE,
            offered_qos_profiles=[q.to_rosbags() for q in offered_qos])
        self.counts[topic] = 0

    def write(self, topic: str, t_ns: int, data: bytes) -> None:
        self._writer.write(self._connections[topic], int(t_ns), data)
        self.counts[topic] += 1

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
        meta = self.path / "metadata.yaml"
        if meta.exists():
            meta.write_text(meta.read_text().replace(*line))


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
