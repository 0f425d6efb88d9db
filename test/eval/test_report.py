"""report / mission metrics on synthetic bags whose figures are known in closed form."""
import json
import math
import subprocess

import numpy as np
import pytest

from agile_nav.bagio import TYPESTORE, BagWriter
from agile_nav.eval.report import make_report
from bag_messages import PoseStamped, diagnostics, header, odometry, planar_pose
from conftest import ROS2RUN


def write_mission_bag(path, with_gt=True, fall=False, planner_ellipse=None, legged=False):
    """Robot goes 1 m/s along +x from (1, 0) to (9, 0) in 8 s after a goal at t = 1 s, turning at
    0.5 rad/s between t = 3 and 4 s in place of nothing else (yaw comes back by t = 5 s)."""
    w = BagWriter(path)
    w.add_topic("/goal_pose", "geometry_msgs/msg/PoseStamped")
    w.add_topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray")
    if with_gt:
        w.add_topic("/ground_truth/odom", "nav_msgs/msg/Odometry")
    if legged:
        w.add_topic("/odometry/legged", "nav_msgs/msg/Odometry")
    ser = TYPESTORE.serialize_cdr
    goal = PoseStamped(header=header(1.0, "map"), pose=planar_pose(9.0, 0.0, 0.0, z=0.0))
    w.write("/goal_pose", int(1e9), ser(goal, "geometry_msgs/msg/PoseStamped"))
    dt = 0.01
    yaw = 0.0
    for i in range(int(12 / dt) + 1):
        t = i * dt
        moving = 1.0 <= t < 9.0
        x = 1.0 + min(max(t - 1.0, 0.0), 8.0)
        wz = 0.5 if 3.0 <= t < 4.0 else (-0.5 if 4.0 <= t < 5.0 else 0.0)
        if with_gt:
            w.write("/ground_truth/odom", int(round(t * 1e9)),
                    ser(odometry(t, x, 0.0, yaw, 1.0 if moving else 0.0, 0.0, wz), "nav_msgs/msg/Odometry"))
        if legged and i % 2 == 0:  # the estimate: 2 % drift forward, +0.02 m/s, 0.5 cm high, 0.5 deg roll
            est = odometry(t, 1.0 + 1.02 * (x - 1.0), 0.0, yaw, (1.0 if moving else 0.0) + 0.02, 0.0, wz)
            est.pose.pose.position.z += 0.005
            h = math.radians(0.5) / 2
            q = est.pose.pose.orientation  # roll 0.5 deg on top of the yaw: q_yaw * q_roll
            q.x, q.y, q.z, q.w = q.w * math.sin(h), q.z * math.sin(h), q.z * math.cos(h), q.w * math.cos(h)
            w.write("/odometry/legged", int(round(t * 1e9)), ser(est, "nav_msgs/msg/Odometry"))
        yaw += wz * dt
        if i % 100 == 0:
            w.write("/diagnostics", int(round(t * 1e9)),
                    ser(diagnostics(0.0, "sim", fallen=str(fall and t > 6).lower(), collisions=0,
                              real_time_factor=1.0), "diagnostic_msgs/msg/DiagnosticArray"))
            w.write("/diagnostics", int(round(t * 1e9)),
                    ser(diagnostics(0.0, "controller", mpc_p50_ms=3.5, wbc_p50_ms=0.6),
                        "diagnostic_msgs/msg/DiagnosticArray"))
            if planner_ellipse is not None:
                w.write("/diagnostics", int(round(t * 1e9)),
                        ser(diagnostics(0.0, "planner", state="following", ellipse_v_mx=planner_ellipse[0],
                                  ellipse_v_my=planner_ellipse[1]), "diagnostic_msgs/msg/DiagnosticArray"))
    w.close()


def test_table_metrics_from_known_motion(tmp_path):
    write_mission_bag(tmp_path / "bag")
    m = make_report(tmp_path / "bag", tmp_path / "out", world=None)
    assert m["reached"] and m["success"] and m["falls"] == 0
    # from the goal (t = 1 s) until within 0.2 m and 0.1 rad of (9, 0, 0): x = 8.8 at t = 8.8 s
    assert m["time_s"] == pytest.approx(7.8, abs=0.02)
    assert m["v_ave_mps"] == pytest.approx(1.0, abs=0.01)
    assert m["v_max_mps"] == pytest.approx(1.0)
    assert m["w_max_radps"] == pytest.approx(0.5)
    assert m["w_ave_radps"] == pytest.approx(1.0 / 7.8, abs=0.01)  # 2 s at 0.5 rad/s
    assert m["max_ellipse"] == pytest.approx(1.0 / 2.4 ** 2, rel=1e-3)  # no ellipse in the bag: the planner's defaults
    assert m["ellipse"]["v_mx"] == 2.4 and m["ellipse"]["source"].startswith("planner defaults")
    assert m["path_length_m"] == pytest.approx(7.8, abs=0.02)
    assert m["controller"]["mpc_p50_ms"] == pytest.approx(3.5)
    saved = json.loads((tmp_path / "out/report.json").read_text())
    assert saved["time_s"] == pytest.approx(m["time_s"])
    md = (tmp_path / "out/report.md").read_text()
    assert "| time [s] | v_ave [m/s]" in md
    for fig in ("path.png", "velocities.png", "ellipse.png"):
        assert (tmp_path / "out" / fig).stat().st_size > 1000


def test_the_ellipse_is_the_planners_from_its_diagnostics(tmp_path):
    """A mission planned with nto_v_mx:=2.0 nto_v_my:=1.0 is scored against that ellipse, and says so."""
    write_mission_bag(tmp_path / "bag", planner_ellipse=(2.0, 1.0))
    m = make_report(tmp_path / "bag", tmp_path / "out")
    assert m["max_ellipse"] == pytest.approx(1.0 / 2.0 ** 2, rel=1e-3)
    assert m["ellipse"] == {"v_mx": 2.0, "v_my": 1.0, "source": "planner diagnostics"}
    assert "| velocity ellipse [m/s] | 2 x 1 (planner diagnostics) |" in (tmp_path / "out/report.md").read_text()


def test_fall_is_not_success(tmp_path):
    write_mission_bag(tmp_path / "bag", fall=True)
    m = make_report(tmp_path / "bag", tmp_path / "out")
    assert m["falls"] == 1 and not m["success"]


def test_missing_topic_gives_a_message_and_what_it_can(tmp_path, installed):
    write_mission_bag(tmp_path / "bag", with_gt=False)
    r = subprocess.run([str(ROS2RUN), "agile_nav", "report", str(tmp_path / "bag"), "--out",
                        str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "no /ground_truth/odom" in r.stderr
    m = json.loads((tmp_path / "out/report.json").read_text())
    assert m["missing_topics"] == ["/ground_truth/odom", "/trajectory"]
    assert not m["success"] and m["goal"] == [9.0, 0.0, 0.0]


def test_not_a_bag_is_exit_2(tmp_path, installed):
    r = subprocess.run([str(ROS2RUN), "agile_nav", "report", str(tmp_path / "nothing")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not a rosbag2 bag" in r.stderr


def test_estimator_accuracy_against_ground_truth(tmp_path):
    write_mission_bag(tmp_path / "bag", legged=True)
    e = make_report(tmp_path / "bag", tmp_path / "out", world=None)["estimator"]
    assert e["velocity_rmse_mps"] == pytest.approx(0.02, abs=1e-3)
    assert e["height_max_error_m"] == pytest.approx(0.005, abs=1e-4)
    assert e["roll_pitch_max_deg"] == pytest.approx(0.5, abs=0.01)
    assert e["drift_percent_of_distance"] == pytest.approx(2.0, abs=0.05)
    assert "estimator velocity_rmse_mps" in (tmp_path / "out/report.md").read_text()


def test_driven_twists_on_the_identified_envelope(tmp_path, installed):
    """`report --envelope`: the mission's body twists (1 m/s forward) against an `identify` summary
    whose forward safe speed is 0.8 m/s (beyond it) and sideways 1.5 m/s."""
    fit = {"ellipse": {"v_mx": 0.8, "v_my": 1.5, "fit": "inscribed"}, "nto_ellipse_margin": 0.1,
           "yaw_envelope": {"0.0": [{"yaw_rate": 0.0, "safe_speed": 0.8, "censored": False}]},
           "safety": {"error": "not fitted"}}
    lines = [{"direction_deg": d, "yaw_rate": 0.0, "safe_speed": s, "first_unsafe": s + 0.25, "censored": False}
             for d, s in ((0.0, 0.8), (90.0, 1.5), (180.0, 0.8), (270.0, 1.5))]
    summary = tmp_path / "summary.json"
    summary.write_text(json.dumps({"lines": lines, "fit": fit}))
    write_mission_bag(tmp_path / "bag")
    m = make_report(tmp_path / "bag", tmp_path / "out", envelope=summary)
    env = m["identified_envelope"]
    assert env["beyond_fraction"] == pytest.approx(1.0) and env["max_ratio"] == pytest.approx(1.0 / 0.8, rel=1e-3)
    assert (tmp_path / "out/envelope.png").stat().st_size > 1000
    assert "measured safe speed: beyond_fraction" in (tmp_path / "out/report.md").read_text()
    # a wider envelope: nothing beyond
    for ln in lines:
        ln["safe_speed"] = 2.0
    summary.write_text(json.dumps({"lines": lines, "fit": fit}))
    assert make_report(tmp_path / "bag", tmp_path / "out2", envelope=summary)["identified_envelope"]["beyond_fraction"] == 0.0
    # the CLI refuses what is not a summary
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2]")
    r = subprocess.run([str(ROS2RUN), "agile_nav", "report", str(tmp_path / "bag"), "--envelope",
                        str(bad), "--out", str(tmp_path / "out3")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "not an `identify --summary` JSON" in r.stderr, r.stderr
