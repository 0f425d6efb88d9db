"""ros2run resolution, send_goal and the rosbags recorder, as a user runs them (subprocesses)."""
import ast
import dataclasses
import math
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import String

from agile_nav.bagio import bag_offered_qos, bag_topics, read_bag
from conftest import (ROOT, ROS2RUN, make_node, ros2run, spin_until, stop_process,
                      wait_for_subscribers)

pytestmark = pytest.mark.usefixtures("installed")


def raw_listener(node, msg_type, topic, qos=10) -> list:
    """What the middleware delivers, still serialized: the bytes a recorder must store."""
    box = []
    node.create_subscription(msg_type, topic, box.append, qos, raw=True)
    return box


def test_every_executable_is_installed(installed):
    tree = ast.parse((ROOT / "setup.py").read_text())
    (executables,) = [ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
                      and getattr(n.targets[0], "id", "") == "EXECUTABLES"]
    assert len(executables) >= 9
    for exe in executables:
        assert (installed / "agile_nav/lib/agile_nav" / exe).is_file(), exe
    assert (installed / "agile_nav/share/ament_index/resource_index/packages/agile_nav").is_file()
    assert (installed / "agile_nav/share/agile_nav/package.xml").is_file()


def test_ros2run_reports_unknown_package_and_executable():
    r = subprocess.run([str(ROS2RUN), "no_such_pkg", "x"], capture_output=True, text=True)
    assert r.returncode != 0 and "Package 'no_such_pkg' not found" in r.stderr
    r = subprocess.run([str(ROS2RUN), "agile_nav", "no_such_exe"], capture_output=True, text=True)
    assert r.returncode != 0 and "No executable found" in r.stderr


def test_send_goal_reaches_another_node(ros_context, executor):
    node = make_node(ros_context, executor, "goal_listener")
    got = []
    node.create_subscription(PoseStamped, "/goal_pose", got.append, 10)
    proc = ros2run("send_goal", "2.5", "-1.0", "0.75", "--frame", "map", "--timeout", "20")
    ok = spin_until(executor, lambda: bool(got) or proc.poll() is not None and not got, 30.0)
    spin_until(executor, lambda: proc.poll() is not None, 15.0)  # it exits by itself once acked
    rc, out, err = stop_process(proc, timeout=5)
    assert ok and got, f"no goal received; send_goal rc={rc} stderr={err}"
    g = got[0]
    assert g.header.frame_id == "map"
    assert (g.pose.position.x, g.pose.position.y) == (2.5, -1.0)
    yaw = math.atan2(2 * g.pose.orientation.w * g.pose.orientation.z,
                     1 - 2 * g.pose.orientation.z ** 2)
    assert yaw == pytest.approx(0.75)
    assert rc == 0, err


@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_send_goal_rejects_non_finite_and_publishes_nothing(ros_context, executor, bad):
    node = make_node(ros_context, executor, "goal_listener")
    got = []
    node.create_subscription(PoseStamped, "/goal_pose", got.append, 10)
    r = subprocess.run([str(ROS2RUN), "agile_nav", "send_goal", "1", bad, "0"], capture_output=True,
                       text=True, timeout=60)
    spin_until(executor, lambda: bool(got), 1.0)
    assert r.returncode == 2 and "finite" in r.stderr
    assert not got


def test_send_goal_times_out_without_subscriber():
    r = subprocess.run([str(ROS2RUN), "agile_nav", "send_goal", "1", "2", "0", "--topic",
                        "/nobody_listens_here", "--timeout", "1"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 1 and "nobody has subscribed" in r.stderr


def test_recorder_sigint_mid_stream_keeps_every_message(ros_context, executor, tmp_path, processes):
    bag = tmp_path / "bag"
    node = make_node(ros_context, executor, "talker")
    chatter = node.create_publisher(String, "/chatter", 10)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    map_pub = node.create_publisher(OccupancyGrid, "/map", latched)
    grid = OccupancyGrid()
    grid.header.frame_id = "map"
    grid.info.width, grid.info.height, grid.info.resolution = 4, 3, 0.05
    grid.data = list(range(12))
    map_pub.publish(grid)  # before the recorder exists: it must still get it (transient local)

    listener = make_node(ros_context, executor, "wire_listener")
    wire_map = raw_listener(listener, OccupancyGrid, "/map", latched)
    proc = ros2run("recorder", ros_args=["-p", f"output:={bag}", "-p", "topics:=['/chatter', '/map']",
                                         "-p", "discovery_period:=0.2"])
    processes.append(proc)
    assert wait_for_subscribers(executor, chatter, 1, 30.0), "recorder never subscribed"
    assert wait_for_subscribers(executor, map_pub, 2, 10.0)
    time.sleep(0.5)
    sent = []
    for i in range(150):  # ~100 Hz
        msg = String(data=f"message {i} " + "x" * (i % 37))
        chatter.publish(msg)
        sent.append(msg)
        executor.spin_once(timeout_sec=0.0)
        time.sleep(0.01)
    stop_process(proc, signal.SIGINT, timeout=20)
    # Messages published after the stop must not break anything either.
    chatter.publish(String(data="after stop"))

    topics = bag_topics(bag)
    assert topics["/chatter"] == ("std_msgs/msg/String", len(sent))
    spin_until(executor, lambda: bool(wire_map), 5.0)
    got = [m.data for m in read_bag(bag, ["/chatter"])]
    # Every message, in order, as serialized: the CDR payload plus the padding to a 4-byte boundary
    # that the inter-process transport adds (Fast CDR leaves alignment bytes uninitialised, so the
    # payload is compared decoded, the length exactly).
    assert len(got) == len(sent)
    for g, m in zip(got, sent):
        ser = serialize_message(m)
        assert len(g) == len(ser) + (-len(ser) % 4) and g[:len(ser)] == ser
    assert [deserialize_message(g, String) for g in got] == sent
    (map_msg,) = list(read_bag(bag, ["/map"]))
    assert map_msg.data == wire_map[0]
    assert deserialize_message(map_msg.data, OccupancyGrid) == \
        deserialize_message(serialize_message(grid), OccupancyGrid)
    (qos,) = bag_offered_qos(bag)["/map"]
    assert qos.durability.name == "TRANSIENT_LOCAL"
    assert (bag / "metadata.yaml").read_text().count("version: 9") == 1
    assert list(bag.glob("*.mcap"))


def test_recorder_never_overwrites_an_existing_bag(tmp_path):
    bag = tmp_path / "exists"
    bag.mkdir()
    r = subprocess.run([str(ROS2RUN), "agile_nav", "recorder", "--ros-args", "-p", f"output:={bag}"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "not overwriting" in r.stderr


def test_recorder_sqlite3_storage(ros_context, executor, tmp_path, processes):
    bag = tmp_path / "sq"
    node = make_node(ros_context, executor, "talker2")
    pub = node.create_publisher(String, "/chatter2", 10)
    proc = ros2run("recorder", ros_args=["-p", f"output:={bag}", "-p", "storage:=sqlite3",
                                         "-p", "topics:=['/chatter2']", "-p", "discovery_period:=0.2"])
    processes.append(proc)
    assert wait_for_subscribers(executor, pub, 1, 30.0)
    time.sleep(0.3)
    for i in range(5):
        pub.publish(String(data=str(i)))
        time.sleep(0.02)
    stop_process(proc, signal.SIGTERM, timeout=20)
    assert [m.decode().data for m in read_bag(bag)] == ["0", "1", "2", "3", "4"]
    assert list(bag.glob("*.db3"))


def test_bad_parameter_stops_the_node_and_a_bad_change_is_refused(ros_context, executor):
    from rclpy.parameter import Parameter

    from agile_nav.nodes.common import declare_config
    from agile_nav.params import ParameterError

    @dataclasses.dataclass
    class Cfg:
        speed: float = dataclasses.field(default=1.0, metadata={"help": "m/s"})
        name: str = "a"

    import rclpy
    node = rclpy.create_node("cfg_test", context=ros_context,
                             parameter_overrides=[Parameter("speed", value="fast")])
    try:
        with pytest.raises(ParameterError, match="speed: expected a number, got 'fast'"):
            declare_config(node, Cfg)
    finally:
        node.destroy_node()
    node = rclpy.create_node("cfg_test", context=ros_context)
    try:
        cfg = declare_config(node, Cfg)
        assert cfg.speed == 1.0
        assert node.describe_parameter("speed").description == "m/s"
        r = node.set_parameters([Parameter("speed", value="slower")])[0]
        assert not r.successful and "number" in r.reason
    finally:
        node.destroy_node()


def test_int_accepted_for_float_parameter(ros_context):
    import rclpy
    from rclpy.parameter import Parameter

    from agile_nav.nodes.common import declare_config

    @dataclasses.dataclass
    class Cfg:
        speed: float = 1.0
        gains: list = dataclasses.field(default_factory=lambda: [1.0, 2.0])

    node = rclpy.create_node("cfg_test2", context=ros_context,
                             parameter_overrides=[Parameter("speed", value=2),
                                                  Parameter("gains", value=[3, 4])])
    try:
        cfg = declare_config(node, Cfg)
        assert cfg.speed == 2.0 and isinstance(cfg.speed, float)
        assert cfg.gains == [3.0, 4.0]
    finally:
        node.destroy_node()
    assert np.isfinite(cfg.speed)


def test_send_goal_waits_for_the_named_node(ros_context, executor):
    node = make_node(ros_context, executor, "not_the_planner")
    got = []
    node.create_subscription(PoseStamped, "/goal_pose", got.append, 10)
    proc = ros2run("send_goal", "1", "2", "0", "--wait-for", "planner", "--timeout", "2")
    spin_until(executor, lambda: proc.poll() is not None, 30.0)
    rc, out, err = stop_process(proc, timeout=5)
    assert rc == 1 and "node(s) 'planner' have not subscribed" in err
    assert not got


def test_empty_list_parameter_default(ros_context):
    import rclpy
    from rclpy.parameter import Parameter

    from agile_nav.nodes.common import declare_config

    @dataclasses.dataclass
    class Cfg:
        extra: list = dataclasses.field(default_factory=list, metadata={"help": "extra values"})

    node = rclpy.create_node("cfg_test3", context=ros_context)
    node2 = rclpy.create_node("cfg_test4", context=ros_context,
                              parameter_overrides=[Parameter("extra", value=[1.5, 2.5])])
    try:
        assert declare_config(node, Cfg).extra == []
        assert declare_config(node2, Cfg).extra == [1.5, 2.5]
    finally:
        node.destroy_node()
        node2.destroy_node()


def test_setup_without_python312_says_so_and_exits_2(tmp_path):
    """On a PATH with no python3.12 (and no pyenv), setup.sh stops before touching anything."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for tool in ("bash", "env", "dirname", "cat", "sha256sum", "cut", "ls", "grep", "sort", "touch"):
        src = shutil.which(tool)
        if src:
            (bin_dir / tool).symlink_to(src)
    if (bin_dir / "python3.12").exists():
        pytest.skip("python3.12 is on the minimal PATH")
    r = subprocess.run([str(ROOT / "scripts/setup.sh")], capture_output=True, text=True, timeout=60,
                       env={"PATH": str(bin_dir), "HOME": str(tmp_path)})
    assert r.returncode == 2
    assert "needs Python 3.12" in r.stderr and r.stderr.count("\n") == 1
