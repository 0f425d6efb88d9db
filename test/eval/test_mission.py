"""The main job end to end: `scripts/demo.sh` on the doorway world through the whole ROS graph (sim in
lockstep, controller, odometry, mapping, planner, recorder, each started with ros2 run), then report."""
import json
import subprocess

import pytest

from agile_nav.bagio import bag_topics
from conftest import ROOT


def agile_nav_processes() -> list[str]:
    """Node processes of this checkout's install tree (not those of another checkout on the machine)."""
    out = subprocess.run(["ps", "-ww", "-eo", "pid,args"], capture_output=True, text=True).stdout  # untruncated
    mine = str(ROOT / "install" / "agile_nav" / "lib" / "agile_nav")
    return [line for line in out.splitlines() if mine in line]


@pytest.fixture
def no_strays():
    before = agile_nav_processes()
    yield
    assert agile_nav_processes() == before, "the demo left node processes running"


def test_doorway_mission_through_the_whole_graph(tmp_path, installed, no_strays):
    out = tmp_path / "doorway"
    r = subprocess.run([str(ROOT / "scripts/demo.sh"), "--world", "doorway", "--timeout", "45",
                        "--wall-timeout", "600", "--out", str(out)],
                       capture_output=True, text=True, timeout=900)
    tail = r.stdout[-3000:] + r.stderr[-2000:]
    assert r.returncode == 0, tail
    assert "SUCCESS: goal reached" in r.stdout, tail
    m = json.loads((out / "report/report.json").read_text())
    assert m["success"] and m["reached"] and m["falls"] == 0 and m["collisions"] == 0
    assert m["final_position_error_m"] < 0.2 and m["final_yaw_error_rad"] < 0.1
    assert m["min_clearance_m"] > 0.0  # the footprint never touched the world's obstacles
    assert 4.0 < m["time_s"] < 45.0 and m["path_length_m"] > 9.0  # the straight line is 9.2 m
    assert 0.2 < m["v_ave_mps"] <= m["v_max_mps"] < 2.5
    assert m["max_ellipse"] <= 1.0
    assert m["controller"] and m["planner"]  # solve and cycle times reached the bag
    topics = bag_topics(out / "bag")  # a standard rosbag2 bag, readable offline
    for t in ("/ground_truth/odom", "/trajectory", "/plan", "/map", "/edf", "/points", "/goal_pose",
              "/diagnostics", "/odom"):
        assert topics.get(t, (None, 0))[1] > 0, f"{t} missing from the bag: {sorted(topics)}"
    for fig in ("path.png", "velocities.png", "ellipse.png"):
        assert (out / "report" / fig).stat().st_size > 1000
    assert "| time [s] | v_ave [m/s]" in (out / "report/report.md").read_text()
