"""TF: sim + controller + odometry (+ recorder) in lockstep for a few sim seconds; the tree on /tf and
/tf_static (map -> odom -> base_link -> lidar_link, the feet, world -> base_link_gt) stamped from /clock;
the tf2_msgs type hash equals Jazzy's; the bag with /tf decodes with the mcap library's ROS 2 decoder."""
import json

import numpy as np
import pytest
from rclpy.parameter import Parameter

tf2_msgs = pytest.importorskip("tf2_msgs.msg", reason="tf2_msgs not built (scripts/setup.sh builds it where it can)")

from rosgraph_msgs.msg import Clock  # noqa: E402

from agile_nav.geometry import rot_from_quat  # noqa: E402
from agile_nav.nodes.controller_node import ControllerNode  # noqa: E402
from agile_nav.nodes.odometry_node import OdometryNode  # noqa: E402
from agile_nav.nodes.recorder_node import Recorder  # noqa: E402
from agile_nav.nodes.sim_node import SimNode  # noqa: E402
from agile_nav.nodes.common import TF_QOS, TF_STATIC_QOS  # noqa: E402
from agile_nav.robot import model as robot  # noqa: E402
from conftest import managed_executor, spin_until  # noqa: E402

# tf2_msgs/msg/TFMessage in ROS 2 Jazzy: the table of every Jazzy type hash in copper-project/copper-rs,
# components/payloads/cu_ros_payloads/all_rihs.md (extracted from a Jazzy install); the same value a real
# Jazzy `ros2 topic info /tf --verbose` reports (shared/design/MEASURED.md).
JAZZY_TFMESSAGE_RIHS01 = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
SIM_SECONDS = 2.5


def _params(d):
    return [Parameter(k, value=v) for k, v in d.items()]


@pytest.fixture(scope="module")
def graph_run(tmp_path_factory):
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    bag = tmp_path_factory.mktemp("tf") / "bag"
    out = {"tf": [], "tf_static": [], "clock": set(), "bag": bag}
    try:
        with managed_executor(ctx) as ex:
            sim = SimNode(context=ctx, parameter_overrides=_params({
                "world": "corridor", "lockstep": True, "lockstep_timeout": 0.5, "lidar_rays": 2000,
                "use_world_start": False, "start": [1.0, 0.0, 0.0], "lockstep_followers": ["odometry:0.15"]}))
            ctl = ControllerNode(context=ctx, parameter_overrides=_params({"initial_pose": [1.0, 0.0, 0.0], "state_source": "estimator"}))
            odo = OdometryNode(context=ctx, parameter_overrides=_params({"initial_pose": [1.0, 0.0, 0.0]}))
            rec = Recorder(context=ctx, parameter_overrides=_params({"output": str(bag)}))
            probe = rclpy.create_node("tf_probe", context=ctx)
            for n in (sim, ctl, odo, rec, probe):
                ex.add_node(n)
            probe.create_subscription(tf2_msgs.TFMessage, "/tf", out["tf"].append, TF_QOS)
            probe.create_subscription(tf2_msgs.TFMessage, "/tf_static", out["tf_static"].append, TF_STATIC_QOS)
            probe.create_subscription(Clock, "/clock",
                                      lambda m: out["clock"].add(m.clock.sec * 10**9 + m.clock.nanosec), 100)
            assert spin_until(ex, lambda: sim.sim.time >= SIM_SECONDS or sim.sim.fallen, 240.0)
            spin_until(ex, lambda: False, 0.5)  # what is in flight
            out["hashes"] = {str(i.topic_type_hash) for i in probe.get_publishers_info_by_topic("/tf")}
            out["sim_time"] = sim.sim.time
            out["fallen"] = sim.sim.fallen
            out["truth"] = sim.sim.base_state()[0]
            rec.close()
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)
    return out


def _latest(messages):
    """child -> (parent, stamp ns, translation, quaternion xyzw) from the newest transform of each child."""
    tree = {}
    for m in messages:
        for t in m.transforms:
            s = t.header.stamp.sec * 10**9 + t.header.stamp.nanosec
            tr, r = t.transform.translation, t.transform.rotation
            if t.child_frame_id not in tree or s >= tree[t.child_frame_id][1]:
                tree[t.child_frame_id] = (t.header.frame_id, s, np.array([tr.x, tr.y, tr.z]),
                                          np.array([r.x, r.y, r.z, r.w]))
    return tree


def _in_root(tree, frame):
    """(root frame, position of `frame` in it, chain of frames)."""
    pos, chain = np.zeros(3), [frame]
    while frame in tree:
        parent, _, xyz, (x, y, z, w) = tree[frame]
        pos = rot_from_quat(w, x, y, z) @ pos + xyz
        frame = parent
        chain.append(frame)
    return frame, pos, chain


def test_tf_tree_from_the_running_graph_stamped_in_sim_time(graph_run):
    assert not graph_run["fallen"] and graph_run["sim_time"] >= SIM_SECONDS
    tree = _latest(graph_run["tf_static"] + graph_run["tf"])
    root, lidar, chain = _in_root(tree, "lidar_link")
    assert chain == ["lidar_link", "base_link", "odom", "map"]
    # the estimate places the lidar where the truth has it (standing at x = 1 m), within a few cm
    truth = graph_run["truth"]
    assert np.linalg.norm(lidar - (truth + np.array(robot.LIDAR_OFFSET))) < 0.05, (lidar, truth)
    assert tree["imu_link"][0] == "base_link"
    for leg in robot.LEGS:
        root, foot, chain = _in_root(tree, f"{leg}_foot")
        assert chain == [f"{leg}_foot", f"{leg}_calf", f"{leg}_thigh", f"{leg}_hip", "base_link", "odom", "map"]
        assert abs(foot[2] - robot.FOOT_RADIUS) < 0.03, (leg, foot)  # standing: the feet on the ground
    assert _in_root(tree, "base_link_gt")[:1] == ("world",)
    # stamps are sim time: each /tf stamp is a /clock time (after the probe heard its first /clock)
    clock = graph_run["clock"]
    stamps = {t.header.stamp.sec * 10**9 + t.header.stamp.nanosec for m in graph_run["tf"] for t in m.transforms}
    stamps = {s for s in stamps if s >= min(clock)}
    assert len(stamps) > 20 and stamps <= clock, sorted(stamps - clock)[:5]
    assert max(stamps) <= graph_run["sim_time"] * 1e9 + 1


def test_generated_tf2_msgs_type_hash_is_jazzys(graph_run):
    assert graph_run["hashes"] and {str(h) for h in graph_run["hashes"]} == {JAZZY_TFMESSAGE_RIHS01}
    from pathlib import Path
    desc = Path(tf2_msgs.__file__).parents[4] / "share/tf2_msgs/msg/TFMessage.json"
    if desc.exists():  # our build (a real Jazzy install keeps it elsewhere)
        assert json.loads(desc.read_text())["type_hashes"][0]["hash_string"] == JAZZY_TFMESSAGE_RIHS01


def test_bag_with_tf_reads_back_with_the_mcap_ros2_decoder(graph_run):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = graph_run["bag"]
    meta = (bag / "metadata.yaml").read_text()
    assert "ros_distro: jazzy" in meta and "ros_distro: rosbags" not in meta
    counts, frames = {}, set()
    with open(next(bag.glob("*.mcap")), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic in ("/tf", "/tf_static"):
                frames |= {t.child_frame_id for t in msg.transforms}
    for topic in ("/tf", "/tf_static", "/clock", "/joint_states", "/odometry/legged", "/robot_description"):
        assert counts.get(topic), (topic, counts)
    assert {"base_link", "odom", "lidar_link", "FL_foot", "base_link_gt"} <= frames
