"""The paper's two-computer split (#19 item 4): the graph across two network namespaces joined by a veth
pair (agile_nav.eval.two_hosts, `demo.sh --two-hosts`), and the test-only link faults of the receiving
nodes (agile_nav.nodes.common.LinkFaultConfig) that stand in for netem where the kernel has none.
The namespace tests need root and iproute2 and say why they skip otherwise."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Header

from agile_nav.eval import mission, two_hosts
from agile_nav.nodes.common import subscribe
from conftest import ROOT, ROS2RUN, make_node, spin_until, stop_process, wait_for_subscribers

WHY_NOT = two_hosts.can_make_namespaces()
needs_namespaces = pytest.mark.skipif(bool(WHY_NOT), reason=f"no network namespaces here: {WHY_NOT}")
RELIABLE = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)


def faulty_receiver(ctx, executor, name: str, **faults):
    node = rclpy.create_node(name, context=ctx, parameter_overrides=[
        Parameter(f"link_fault_{k}", value=v) for k, v in faults.items()])
    executor.add_node(node)
    return node


# ---------------------------------------------------------------- the receiving node's link faults

def test_link_faults_drop_about_the_fraction_asked_of_the_topics_named_only(ros_context, executor):
    rx = faulty_receiver(ros_context, executor, "receiver", topics="/probe", drop=0.25)
    faulted, clean = [], []
    subscribe(rx, Header, "probe", faulted.append, RELIABLE)  # a relative name resolves to /probe
    subscribe(rx, Header, "/other", clean.append, RELIABLE)
    tx = make_node(ros_context, executor, "sender")
    pubs = [tx.create_publisher(Header, t, RELIABLE) for t in ("/probe", "/other")]
    assert all(wait_for_subscribers(executor, p) for p in pubs)
    n = 400
    for i in range(n):
        for p in pubs:
            p.publish(Header(frame_id=str(i)))
        executor.spin_once(timeout_sec=0.0)
    assert spin_until(executor, lambda: len(clean) == n, 20.0), len(clean)
    spin_until(executor, lambda: False, 0.5)
    # binomial(400, 0.75): sd 8.7 messages; 4 sd either side
    assert abs(len(faulted) - 0.75 * n) <= 35, len(faulted)
    assert rx._agile_link_faults.dropped == n - len(faulted)  # noqa: SLF001
    assert [int(m.frame_id) for m in faulted] == sorted(int(m.frame_id) for m in faulted)


def test_link_fault_delay_shifts_arrival_on_the_steady_clock(ros_context, executor):
    # use_sim_time with no /clock: sim time stands still, a link's delay must not
    rx = faulty_receiver(ros_context, executor, "receiver", topics="/probe", delay=0.2)
    rx.set_parameters([Parameter("use_sim_time", value=True)])
    ref = make_node(ros_context, executor, "reference")
    sent, late, direct = {}, {}, {}
    subscribe(rx, Header, "/probe", lambda m: late.setdefault(m.frame_id, time.monotonic()), RELIABLE)
    ref.create_subscription(Header, "/probe", lambda m: direct.setdefault(m.frame_id, time.monotonic()), RELIABLE)
    pub = make_node(ros_context, executor, "sender").create_publisher(Header, "/probe", RELIABLE)
    assert wait_for_subscribers(executor, pub, 2)
    for i in range(20):
        sent[str(i)] = time.monotonic()
        pub.publish(Header(frame_id=str(i)))
        spin_until(executor, lambda: False, 0.03)
    assert spin_until(executor, lambda: len(late) == 20, 10.0), len(late)
    for k, t in sent.items():
        assert late[k] - t >= 0.2, (k, late[k] - t)  # held the delay asked, though sim time never moved
        assert direct[k] < late[k]  # the same message, unfaulted, came first
    assert list(late) == [str(i) for i in range(20)]  # order kept, as on one link


def test_bad_link_fault_values_stop_each_receiving_node_at_start_up(installed):
    procs = {node: subprocess.Popen([str(ROS2RUN), "agile_nav", node, "--ros-args", "-p", "link_fault_drop:=1.5",
                                     "-p", "link_fault_delay:=-0.1", "-p", "link_fault_topics:=points"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for node in two_hosts.FAULTABLE}  # at once: each takes seconds to import
    for node, proc in procs.items():
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 2, (node, proc.returncode, err[-2000:])
        for bad in ("link_fault_drop = 1.5 is out of range", "link_fault_delay = -0.1 is out of range",
                    "link_fault_topics = 'points' is out of range"):
            assert bad in err, (node, err[-2000:])


# ---------------------------------------------------------------- two namespaces

def namespaces() -> str:
    return subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout


@needs_namespaces
def test_netem_is_applied_or_its_absence_said_and_nothing_is_left(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "agile_nav.eval.mission", "--two-hosts", "--world", "open",
                             "--netem", "delay 5ms 2ms loss 1%", "--out", str(tmp_path / "m"), "--ready-timeout", "1",
                             "--overlay", "none"], cwd=ROOT, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    out, err = proc.communicate(timeout=120)
    hosts = two_hosts.TwoHosts(str(os.getpid()))
    hosts.up()
    try:  # does this kernel have netem?
        probe = subprocess.run(hosts.wrap("robot", ["tc", "qdisc", "add", "dev", hosts.dev("robot"), "root",
                                                    "netem", "delay", "5ms"]), capture_output=True, text=True)
    finally:
        hosts.down()
    if probe.returncode != 0:  # no: the mission refuses at once, saying so
        assert "qdisc" in probe.stderr, probe.stderr
        assert proc.returncode == 2, out[-2000:] + err[-2000:]
        assert "no netem qdisc" in err and "--link-faults" in err, err
    else:  # yes: it ran with the qdisc on the link
        assert "netem 'delay 5ms 2ms loss 1%'" in out, out[-2000:]
    assert not two_hosts.TwoHosts(str(proc.pid)).exists(), namespaces()


@needs_namespaces
def test_the_probe_measures_latency_across_the_link_and_the_faults_apply_there():
    clean = json.loads(subprocess.run(
        [sys.executable, str(ROOT / "scripts/link_latency.py"), "--count", "200", "--rate", "100"],
        capture_output=True, text=True, timeout=120, check=True).stdout.strip().splitlines()[-1])
    assert clean["received"] == 200 and clean["p50_ms"] > 0
    assert clean["link_bytes"] >= 200 * clean["size"]  # every byte went over the veth: no shortcut
    faulty = json.loads(subprocess.run(
        [sys.executable, str(ROOT / "scripts/link_latency.py"), "--count", "200", "--rate", "100",
         "--link-faults", "topics=/link_probe drop=0.2 delay=0.05"],
        capture_output=True, text=True, timeout=120, check=True).stdout.strip().splitlines()[-1])
    assert abs(faulty["received"] - 160) <= 23, faulty  # binomial(200, 0.8): sd 5.7
    assert faulty["p50_ms"] >= 50.0 and faulty["p50_ms"] > clean["p50_ms"], (faulty, clean)


class Monitor:
    """The `monitor` node's JSON lines, the newest kept."""

    def __init__(self, proc):
        self.proc, self.last, self.poses = proc, {}, []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            try:
                self.last = json.loads(line)
            except ValueError:
                continue
            if self.last.get("pose"):
                self.poses.append(self.last["pose"])

    def wait(self, predicate, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.last and predicate(self.last):
                return True
            time.sleep(0.1)
        return False


@needs_namespaces
def test_real_nodes_talk_across_the_two_hosts(tmp_path, installed):
    """sim + controller + monitor on the robot host, planner on the planning host: the goal and the
    sim's /ground_truth/odom reach the planner, whose /trajectory reaches the controller: the robot
    walks towards the goal; what crossed went over the veth."""
    from agile_nav.sim.world import World
    world = World.load("open")
    params = mission.graph_parameters(world, state_source="ground_truth", controller_state="ground_truth",
                                      static_map=str(world.write_nav2_map(tmp_path / "map.yaml")))
    hosts = two_hosts.TwoHosts(str(os.getpid()))
    hosts.up()
    env = two_hosts.env()
    procs = {}
    try:
        for name in ("sim", "controller", "planner"):
            cmd = mission.ros2run_cmd(name, param_file=mission.config_file(name), params=[
                f"{k}:={mission._ros_value(v)}" for k, v in params[name].items()])  # noqa: SLF001
            procs[name] = subprocess.Popen(hosts.wrap(two_hosts.HOST_OF[name], cmd), env=env, text=True,
                                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        procs["monitor"] = subprocess.Popen(hosts.wrap("robot", mission.ros2run_cmd("monitor", "--period", "0.1")),
                                            env=env, text=True, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                            start_new_session=True)
        mon = Monitor(procs["monitor"])
        assert mon.wait(lambda s: all(s["seen"].get(n, 3) != 3 for n in ("sim", "controller", "planner"))
                        and s["pose"], 90.0), (mon.last, {n: p.poll() for n, p in procs.items()})
        x0, y0, _ = mon.last["pose"]
        goal = subprocess.run(hosts.wrap("robot", [str(ROS2RUN), "agile_nav", "send_goal", f"{x0 + 1.5:.3f}", f"{y0:.3f}",
                                                   "0.0", "--timeout", "30", "--wait-for", "planner"]),
                              env=env, capture_output=True, text=True, timeout=60)
        assert goal.returncode == 0, goal.stderr
        assert mon.wait(lambda s: s["planner_state"] in ("following", "reached"), 60.0), mon.last
        assert mon.wait(lambda s: math.hypot(s["pose"][0] - x0, s["pose"][1] - y0) > 0.3, 60.0), mon.last
        assert not mon.last["fallen"]
        rx = hosts.link_bytes()
        # the planner's input (500 Hz odometry) and the controller's (/trajectory at 10 Hz) crossed the link
        assert rx["planning"] > 1e6 and rx["robot"] > 1e4, rx
    finally:
        for p in procs.values():
            stop_process(p, timeout=10.0)
        hosts.down()
    assert hosts.ns("robot") not in namespaces()


@needs_namespaces
def test_the_mission_puts_nodes_on_their_hosts_and_removes_the_namespaces_when_interrupted(tmp_path, installed):
    proc = subprocess.Popen([sys.executable, "-m", "agile_nav.eval.mission", "--two-hosts", "--world", "open",
                             "--out", str(tmp_path / "m"), "--overlay", "none",
                             "--link-faults", "topics=/points drop=0.5"], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    mine = two_hosts.TwoHosts(str(proc.pid))
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and not (tmp_path / "m/logs/monitor.log").exists():  # every node started
            time.sleep(0.2)
        assert mine.exists(), namespaces()
        for name, host in two_hosts.HOST_OF.items():  # the command line each node was started with
            log = tmp_path / "m/logs" / f"{name}.log"
            if name in ("monitor", "send_goal"):  # their commands are not logged
                continue
            cmd = log.read_text().splitlines()[0]
            assert cmd.startswith(f"ip netns exec {mine.ns(host)} "), (name, cmd)
            faulted = host == "planning"  # --fault-host's default
            assert ("link_fault_topics:=/points" in cmd) == faulted and ("link_fault_drop:=0.5" in cmd) == faulted, cmd
        time.sleep(2.0)  # the nodes are starting in the namespaces
        os.kill(proc.pid, signal.SIGINT)  # Ctrl-C to the harness alone
        out, _ = proc.communicate(timeout=90)
        assert proc.returncode != 0
        assert "stopping: interrupted" in out, out[-2000:]
        assert not mine.exists(), namespaces()
    finally:  # a failed check must not leave the harness and its nodes running: Ctrl-C stops them all
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGINT)
            try:
                proc.communicate(timeout=90)  # (reading its output: a full pipe would block it)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
