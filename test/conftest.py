"""Node-test harness: an isolated ROS domain per test run, an rclpy Context per test, and helpers
to wait for discovery and messages. Serves in-process node tests and `ros2 run` subprocess tests.

- The domain id is reserved with ros-jazzy-domain-coordinator for the whole session (so parallel
  runs on one machine do not hear each other), discovery is limited to localhost, and both are put
  in os.environ so that subprocesses started by tests inherit them.
- `ros_context` gives a fresh initialised rclpy Context, shut down after the test.
- `ros2run(...)` starts `scripts/ros2run agile_nav <exe> ...` as a subprocess in its own process
  group; `stop_process` sends SIGINT (like Ctrl-C) and kills what does not stop.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import pytest

ROOT = Path(__file__).resolve().parent.parent
ROS2RUN = ROOT / "scripts" / "ros2run"

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
_domain_cm = None


def pytest_configure(config):
    global _domain_cm
    if "ROS_DOMAIN_ID" in os.environ and os.environ.get("AGILE_NAV_KEEP_DOMAIN"):
        return
    try:
        from domain_coordinator import domain_id
        _domain_cm = domain_id()
        os.environ["ROS_DOMAIN_ID"] = str(_domain_cm.__enter__())
    except Exception:  # no coordinator: a pid-derived id in the valid range keeps runs apart
        os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 100)


def pytest_unconfigure(config):
    if _domain_cm is not None:
        _domain_cm.__exit__(None, None, None)


def pytest_report_header(config):
    return (f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')}")


@pytest.fixture
def ros_context():
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)


@contextlib.contextmanager
def managed_executor(ctx, kind: str = "single"):
    """An executor (`single` or `events`, see agile_nav.nodes.common.make_executor) whose nodes are
    destroyed afterwards."""
    from agile_nav.nodes.common import make_executor
    ex = make_executor(kind, context=ctx)
    try:
        yield ex
    finally:
        for n in list(ex.get_nodes()):
            ex.remove_node(n)
            n.destroy_node()
        ex.shutdown()


@pytest.fixture
def executor(ros_context):
    with managed_executor(ros_context) as ex:
        yield ex


def make_node(ctx, executor, name: str, **kwargs):
    """A plain rclpy node in the test's context, added to the executor."""
    import rclpy
    node = rclpy.create_node(name, context=ctx, **kwargs)
    executor.add_node(node)
    return node


def spin_until(executor, predicate: Callable[[], bool], timeout: float, step: float = 0.02) -> bool:
    """Spin `executor` until predicate() is true or `timeout` seconds (wall time) pass."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        executor.spin_once(timeout_sec=step)
    return predicate()


def collect(node, msg_type, topic: str, qos=10) -> list:
    """Subscribe and append every message to the returned list."""
    box: list = []
    node.create_subscription(msg_type, topic, box.append, qos)
    return box


def wait_for_message(executor, node, msg_type, topic: str, timeout: float = 10.0, qos=10,
                     predicate: Callable | None = None):
    """The first message on `topic` (satisfying `predicate`) within `timeout`; AssertionError else."""
    box = []

    def cb(m):
        if predicate is None or predicate(m):
            box.append(m)

    sub = node.create_subscription(msg_type, topic, cb, qos)
    try:
        assert spin_until(executor, lambda: bool(box), timeout), \
            f"no message on {topic} within {timeout} s"
        return box[0]
    finally:
        node.destroy_subscription(sub)


def wait_for_subscribers(executor, publisher, count: int = 1, timeout: float = 10.0) -> bool:
    return spin_until(executor, lambda: publisher.get_subscription_count() >= count, timeout)


def wait_for_publishers(executor, node, topic: str, count: int = 1, timeout: float = 10.0) -> bool:
    return spin_until(executor, lambda: node.count_publishers(topic) >= count, timeout)


# ---------------------------------------------------------------- subprocesses


def ros2run(exe: str, *args: str, ros_args: list[str] | None = None, **popen_kwargs):
    """Start `scripts/ros2run agile_nav exe args... [--ros-args ...]` in a new process group."""
    cmd = [str(ROS2RUN), "agile_nav", exe, *args]
    if ros_args:
        cmd += ["--ros-args", *ros_args]
    popen_kwargs.setdefault("stdout", subprocess.PIPE)
    popen_kwargs.setdefault("stderr", subprocess.PIPE)
    popen_kwargs.setdefault("text", True)
    return subprocess.Popen(cmd, start_new_session=True, env=popen_kwargs.pop("env", os.environ.copy()),
                            **popen_kwargs)


def stop_process(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 10.0):
    """Send `sig` to the process group, wait, kill what is left; returns (rc, stdout, stderr)."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
    return proc.returncode, out, err


@pytest.fixture
def processes():
    """Collects Popen objects; whatever a test leaves running is stopped after it."""
    procs: list[subprocess.Popen] = []
    yield procs
    for p in procs:
        if p.poll() is None:
            stop_process(p, timeout=5.0)


@pytest.fixture(scope="session")
def installed():
    """The colcon install tree exists (scripts/test.sh builds it before pytest runs)."""
    marker = ROOT / "install/agile_nav/share/ament_index/resource_index/packages/agile_nav"
    if not marker.exists():
        subprocess.run([str(ROOT / "scripts/setup.sh")], check=True)
    return ROOT / "install"


sys.path.insert(0, str(ROOT))
