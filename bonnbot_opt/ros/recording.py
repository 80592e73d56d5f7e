"""Recording runs as rosbag2 (MCAP storage) and reading them back, through ``rosbags`` (pure Python, no ROS CLI).

A :class:`BagRecorder` subscribes to topics in *raw* mode (the CDR bytes as they came over DDS) and writes each
message with its receipt time (node clock, ns) into a rosbag2 folder (``metadata.yaml`` + one ``.mcap`` file) —
what ``ros2 bag record -s mcap`` writes, so ``ros2 bag``, Foxglove and ``rosbags`` read it. The message
definitions come from ``rosbags``' type store for the installed ROS release (kilted). Custom metadata
(``custom_data`` in ``metadata.yaml``) carries what a replay needs: ``bonnbot.node_config`` (the recording node's
resolved configuration, JSON), ``bonnbot.t0_clock`` (the clock of simulation time 0, s) and
``bonnbot.version``.

:func:`read_bag` reads a bag back (messages in log-time order, raw or decoded with ``rosbags``' own CDR
deserialiser), independent of rclpy.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bonnbot_opt.errors import InvalidInputError

#: The ROS release whose message definitions go into the bag (the installed message packages').
TYPESTORE = "ROS2_KILTED"


def msgtype_name(cls: type) -> str:
    """``geometry_msgs/msg/PoseArray`` for the rclpy class ``geometry_msgs.msg.PoseArray``."""
    pkg = cls.__module__.split(".")[0]
    return f"{pkg}/msg/{cls.__name__}"


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(getattr(Stores, TYPESTORE))


def check_new_bag(path: str | Path, option: str = "--record") -> Path:
    """``path`` if a bag can be created there (it must not exist: rosbag2 folders are never overwritten)."""
    p = Path(path)
    if p.exists():
        raise InvalidInputError(option, f"{p} exists already (a bag is a new folder; choose another name)")
    if not p.parent.exists():
        raise InvalidInputError(option, f"folder {p.parent} does not exist")
    return p


class BagRecorder:
    """Record ``topics`` (name → rclpy message class) seen by ``node`` into a new bag at ``path``."""

    def __init__(self, node: Any, path: str | Path, topics: Mapping[str, type], qos: Any) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.node = node
        self.path = check_new_bag(path)
        self.writer = Writer(self.path, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.counts: dict[str, int] = {}
        store = _typestore()
        for topic, cls in topics.items():
            name = node.resolve_topic_name(topic)
            conn = self.writer.add_connection(name, msgtype_name(cls), typestore=store)
            self.counts[name] = 0
            node.create_subscription(cls, topic, self._writer_for(conn, name), qos, raw=True)
        self.closed = False

    def _writer_for(self, conn: Any, name: str) -> Any:
        def write(raw: bytes) -> None:
            if not self.closed:
                self.writer.write(conn, self.node.get_clock().now().nanoseconds, raw)
                self.counts[name] += 1

        return write

    def set_metadata(self, key: str, value: str) -> None:
        self.writer.set_custom_data(key, value)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.writer.close()


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: topic, rosbag2 type name, log time (ns) and the CDR bytes."""

    topic: str
    msgtype: str
    log_ns: int
    raw: bytes


@dataclass(frozen=True)
class Bag:
    """A bag read back: its messages (log-time order) and custom metadata."""

    messages: list[BagMessage]
    custom: dict[str, str]

    def topics(self) -> dict[str, int]:
        """Message count per topic."""
        out: dict[str, int] = {}
        for m in self.messages:
            out[m.topic] = out.get(m.topic, 0) + 1
        return out

    def decode(self, m: BagMessage) -> Any:
        """``m`` decoded by ``rosbags``' CDR deserialiser (its own dataclasses, not rclpy's)."""
        return _typestore().deserialize_cdr(m.raw, m.msgtype)

    def node_config(self) -> dict[str, Any]:
        """The recording node's configuration (nested sections), from ``bonnbot.node_config``."""
        if "bonnbot.node_config" not in self.custom:
            raise InvalidInputError("--replay", "the bag has no bonnbot.node_config (not recorded by play-sim)")
        return dict(json.loads(self.custom["bonnbot.node_config"]))


def read_bag(path: str | Path) -> Bag:
    """Every message of the bag at ``path`` (a rosbag2 folder) and its custom metadata."""
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    p = Path(path)
    if not (p / "metadata.yaml").is_file():
        raise InvalidInputError("--replay", f"{p} is not a rosbag2 folder (no metadata.yaml)")
    try:
        with Reader(p) as reader:
            msgs = [BagMessage(c.topic, c.msgtype, int(t), bytes(raw)) for c, t, raw in reader.messages()]
            meta = getattr(reader.storage, "metadata", None)  # the rosbag2 folder reader's metadata.yaml
            custom = dict(getattr(meta, "custom", None) or {})
    except ReaderError as exc:
        raise InvalidInputError("--replay", f"{p}: {exc}") from None
    msgs.sort(key=lambda m: m.log_ns)
    return Bag(msgs, {str(k): str(v) for k, v in custom.items()})


def iter_topic(bag: Bag, topic: str) -> Iterator[BagMessage]:
    """The messages of one topic, in log-time order."""
    return (m for m in bag.messages if m.topic == topic)
