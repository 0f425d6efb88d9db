"""A navigation pose that jumps mid-mission (#16): the doorway mission through the whole graph, on
KISS-ICP /odom, with the odometry restarted 1 m and 0.3 rad off its pose once the robot is through the
door (`scripts/pose_faults.py`, a relocalisation as a localiser makes it). The controller takes the jump
at once and reports it, the planner replans from the jumped pose, and the robot ends where the jumped
frame puts the goal: no fall, no collision."""
import importlib.util
import json

from agile_nav.eval import mission
from conftest import ROOT

spec = importlib.util.spec_from_file_location("pose_faults", ROOT / "scripts" / "pose_faults.py")
pose_faults = importlib.util.module_from_spec(spec)
spec.loader.exec_module(pose_faults)


def test_a_pose_jump_mid_mission_is_survived_and_the_jumped_goal_reached(tmp_path, installed, capsys):
    out = tmp_path / "jump"
    rc = pose_faults.main(["--jump", "1.0", "0.0", "0.3", "--jump-near", "3.2", "--world", "doorway", "--overlay",
                           "none", "--planner-param", "search_v_ref:=0.8", "search_w_ref:=1.2", "--timeout", "40",
                           # (a planner failure ends the mission only once the planner gives the goal up: in one CI
                           # run its retry planned the robot out of a start_in_collision 3.1 s after braking)
                           "--wall-timeout", "600", "--out", str(out)])
    f = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert f["odom_after"] is not None, f  # the jump was made
    moved = [a - b for a, b in zip(f["odom_after"], f["odom_before"])]
    assert abs(moved[0] - 1.0) < 1e-6 and abs(moved[2] - 0.3) < 1e-6, f
    assert not f["fallen"] and f["collisions"] == 0, f
    assert f["reached"] and f["end_to_goal_in_world_m"] < pose_faults.GOAL_TOLERANCE, f
    assert rc == 0, f
    ctl = (out / "logs" / "controller.log").read_text()
    assert "jumped" in ctl, "the controller did not report the jump"
