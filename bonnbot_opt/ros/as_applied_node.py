"""The as-applied writer node: the controller's ``as_applied`` topic in, the as-applied file out (DESIGN §16).

=================  ================================  ===================================================================
``as_applied``     ``std_msgs/String`` in (JSON)      one pulse per message (:func:`~bonnbot_opt.ros.messages.
                                                      as_applied_msg`), subscribed reliable with the controller's depth
=================  ================================  ===================================================================

Every row received is kept and the file is written with :func:`bonnbot_opt.sim.as_applied.write` — the record of
``simulate --as-applied`` and ``run --as-applied``, the same columns and schema (GeoJSON: one Point feature per pulse
at its lat/lon, null geometry without a datum; Parquet) — in time order (``t_s``, then ``head``), atomically: every
``flush_s`` seconds when rows came in since the last write (a killed writer leaves the record up to then) and at
shutdown. A message that is not a pulse is dropped and counted (logged, throttled). ``bonnbot-opt ros as-applied
--output FILE`` runs it; ``ros bringup --as-applied FILE`` starts it before the controller and stops it after.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from bonnbot_opt.ros import _node
from bonnbot_opt.ros import messages as M

#: As the controller's publisher (:data:`~bonnbot_opt.ros.controller_node.AS_APPLIED_QOS`).
QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


class AsAppliedWriter(Node):
    """See the module docstring. ``path``: the file (``.geojson``/``.json``/``.parquet``); ``flush_s``: how often
    (s) the file is rewritten while rows come in (0: only at shutdown)."""

    def __init__(self, path: str | Path, flush_s: float = 5.0, name: str = "as_applied") -> None:
        super().__init__(name)
        from bonnbot_opt.sim.as_applied import write

        self.path = Path(path)
        self._write = write
        self.rows: list[dict[str, Any]] = []
        self.dropped = 0
        self._dirty = False
        self.create_subscription(M.String, "as_applied", self._on_pulse, QOS)
        if flush_s > 0:
            self.create_timer(float(flush_s), self.flush)
        self.get_logger().info(f"as-applied: writing {self.path}")

    def _on_pulse(self, msg: M.String) -> None:
        try:
            self.rows.append(M.as_applied_from_msg(msg))
        except M.MalformedMessage as exc:
            self.dropped += 1
            self.get_logger().warning(f"dropped as_applied message: {exc}", throttle_duration_sec=1.0)
            return
        self._dirty = True

    def flush(self) -> None:
        """Write the file when rows came in since the last write."""
        if self._dirty:
            self._dirty = False
            self._write(self.path, sorted(self.rows, key=lambda r: (r["t_s"], r["head"])))

    def shutdown(self) -> None:
        """Take what is still queued, then write the file (always: an empty record says no pulse was seen)."""
        ex = self.executor  # the last messages of a controller that stopped just before: still queued here
        if ex is not None:
            t_end = time.monotonic() + 0.3
            while time.monotonic() < t_end:
                ex.spin_once(timeout_sec=0.02)
        self._dirty = True
        self.flush()
        n_on = sum(r["commanded"] for r in self.rows)
        self.get_logger().info(f"as-applied: wrote {self.path}: {n_on} pulses commanded, "
                               f"{len(self.rows) - n_on} skipped, {self.dropped} messages dropped")


def main(path: str | Path, ros_args: list[str] | None, flush_s: float = 5.0) -> int:
    """Run the writer until SIGINT/SIGTERM (the ``bonnbot-opt ros as-applied`` command)."""
    return _node.run(ros_args, lambda: AsAppliedWriter(path, flush_s), shutdown=lambda n: n.shutdown())
