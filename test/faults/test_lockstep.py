"""Lockstep covers every follower in sim time (#20 item 8): mapping and odometry run on the sim's clock
with the graph's config and report /lockstep/done with sim times, so a lockstep sim holds for them; and
a periodic follower whose tick goes without a report does not freeze sim time for seconds."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header

from agile_nav import conversions as conv
from agile_nav.nodes.common import LOCKSTEP_DONE_TOPIC, LockstepReporter
from agile_nav.nodes.mapping_node import MappingNode
from agile_nav.nodes.odometry_node import OdometryNode
from agile_nav.params import config_path, read_ros_params
from conftest import collect, make_node, spin_until

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "nodes"))
from test_sim_node import StandController, executor, start_sim  # noqa: E402,F401  (fixture: EventsExecutor)

LAG = 0.15  # the sim's default lockstep_followers lag


def graph_node(cls, ctx, executor, name: str, **params):
    """The node as the mission starts it: its config/<name>.yaml, then `params`."""
    values = {**read_ros_params(config_path(name), name), **params}
    node = cls(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
    executor.add_node(node)
    return node


class FreezeWatch:
    """Wall-time gaps during which sim time (/clock) did not advance."""

    def __init__(self, node):
        self.last: tuple[float, float] | None = None  # (sim, wall) of the last advance
        self.longest = 0.0
        node.create_subscription(Clock, "/clock", self._on_clock, 50)

    def _on_clock(self, msg):
        t, now = conv.stamp_to_sec(msg.clock), time.monotonic()
        if self.last is None or t > self.last[0]:
            if self.last is not None:
                self.longest = max(self.longest, now - self.last[1])
            self.last = (t, now)


def test_mapping_and_odometry_report_sim_times_and_the_sim_holds_for_them(ros_context, executor):
    sim = start_sim(ros_context, executor, world="corridor", lockstep=True, lockstep_timeout=0.5, odom_rate=100.0,
                    imu_rate=100.0, lidar_rays=1000, lockstep_follower_timeout=3.0)  # default followers
    (x, y, yaw) = sim.start
    StandController(make_node(ros_context, executor, "controller"))
    mapping = graph_node(MappingNode, ros_context, executor, "mapping", odom_topic="/ground_truth/odom",
                         bounds=[-1.0, -5.0, 31.0, 5.0])
    odometry = graph_node(OdometryNode, ros_context, executor, "odometry", initial_pose=[x, y, 0.3, 0.0, 0.0, yaw])
    probe = make_node(ros_context, executor, "probe")
    reports: list[tuple[str, float, float]] = []  # (node, stamp, the sim's time when it was heard)
    probe.create_subscription(Header, LOCKSTEP_DONE_TOPIC,
                              lambda m: reports.append((m.frame_id, conv.stamp_to_sec(m.stamp), sim.sim.time)), 50)
    assert spin_until(executor, lambda: sim.sim.time >= 1.5, 60.0), sim.sim.time
    for name in ("mapping", "odometry"):
        seen = [(stamp, t) for who, stamp, t in reports if who == name]
        assert len(seen) >= 8, (name, len(seen))
        # sim times, not wall-clock times: at most a scan ahead of the sim, never more than the lag behind
        for stamp, t in seen:
            assert t - LAG - 1e-6 <= stamp <= t + 0.1 + 1e-6, (name, stamp, t)
    # the sim waits for them: sim time never ran more than the lag past either's latest report
    done = sim.status()["lockstep_followers_done"]
    assert {"mapping", "odometry"} <= set(done)
    for name in ("mapping", "odometry"):
        assert sim.sim.time <= done[name] + LAG + 1e-6, (name, done[name], sim.sim.time)
    assert not sim.sim.fallen
    # a sim stall (sim time stands still for 2 wall s: longer than the odometry's gap and lost timeouts
    # and the mapping's stale timeout) is no gap in their input: their watchdogs run on the sim's clock
    assert odometry.registered > 0 and mapping.integrated > 0
    executor.remove_node(sim)
    spin_until(executor, lambda: False, 2.5)
    assert "no scans" not in odometry.diag.message and "lost track" not in odometry.diag.message, odometry.diag.message
    assert not mapping.diag.message.startswith("map stale"), mapping.diag.message
    executor.add_node(sim)  # destroyed with the others


class TickFollower:
    """A follower on a 10 Hz sim-time timer, reporting each tick as a periodic node does; one tick goes
    without its report (a skipped tick)."""

    def __init__(self, node, skip_tick: int):
        self.node, self.skip_tick, self.ticks = node, skip_tick, 0
        self.lockstep = LockstepReporter(node)
        self.timer = node.create_timer(0.1, self._on_tick)

    def _on_tick(self):
        self.ticks += 1
        if self.ticks != self.skip_tick:
            self.lockstep.done_until_next(self.timer)


def test_a_follower_tick_without_a_report_does_not_freeze_sim_time(ros_context, executor):
    sim = start_sim(ros_context, executor, lockstep=True, lockstep_timeout=0.5, odom_rate=50.0, imu_rate=50.0,
                    lidar_rays=200, lockstep_followers=["ticker:0.15"], lockstep_follower_timeout=3.0)
    StandController(make_node(ros_context, executor, "controller"))
    follower = TickFollower(make_node(ros_context, executor, "ticker",
                                      parameter_overrides=[Parameter("use_sim_time", value=True)]), skip_tick=5)
    watch = FreezeWatch(make_node(ros_context, executor, "watch"))
    heard = collect(make_node(ros_context, executor, "probe"), Header, LOCKSTEP_DONE_TOPIC, 50)
    assert spin_until(executor, lambda: sim.sim.time >= 2.0, 60.0), (sim.sim.time, follower.ticks)
    assert follower.ticks >= 15 and len([m for m in heard if m.frame_id == "ticker"]) >= 10
    # the tick that went without a report held sim time for well under the 3 s follower timeout
    assert watch.longest < 1.0, watch.longest
    # and the follower is waited for: silent, it holds sim time within the lag of its last report
    follower.timer.cancel()
    spin_until(executor, lambda: False, 1.0)
    last = max(conv.stamp_to_sec(m.stamp) for m in heard if m.frame_id == "ticker")
    assert sim.holds > 0 and last < sim.sim.time <= last + 0.15 + 1e-6, (last, sim.sim.time)
