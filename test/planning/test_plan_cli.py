"""The offline `plan` CLI: exit codes 0/1/2, the JSON it prints, --no-optimize, --no-yaw, --plot."""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agile_nav.planning.cli import main
from agile_nav.gridmap import GridMap

ROOT = Path(__file__).resolve().parents[2]
TRAJ_KEYS = {"t", "x", "y", "yaw", "vx", "vy", "wz", "ax", "ay", "alpha"}
STATS_KEYS = {"search_ms", "optimize_ms", "duration_s", "max_ellipse", "min_clearance_m"}


@pytest.fixture(scope="module")
def map_yaml(tmp_path_factory):
    # 8 x 4 m room, a 1 x 2 m pillar in the middle, a sealed 1 x 1 m cell in the top-right corner
    occ = np.zeros((80, 160), bool)
    occ[20:60, 70:90] = True
    occ[58:60, 138:160] = True
    occ[58:80, 138:140] = True
    return GridMap(occ, 0.05, (0.0, 0.0)).save_nav2(tmp_path_factory.mktemp("map") / "room.yaml")


def run(capsys, *args):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_plan_search_only_json(map_yaml, capsys):
    code, out, _ = run(capsys, "--map", map_yaml, "--start", 1, 2, 0, "--goal", 7, 2, 1.57, "--no-optimize")
    assert code == 0
    res = json.loads(out)
    assert res["ok"] and res["reason"] == "ok"
    wp = np.array(res["search"]["waypoints"])
    assert wp.shape[1] == 3 and np.allclose(wp[0], [1, 2, 0]) and np.allclose(wp[-1, :2], [7, 2])
    traj = res["trajectory"]
    assert set(traj) == TRAJ_KEYS and len({len(v) for v in traj.values()}) == 1
    t = np.array(traj["t"])
    assert t[0] == 0 and np.allclose(np.diff(t)[:-1], 0.05) and t[-1] == pytest.approx(res["stats"]["duration_s"], abs=1e-6)
    assert abs(math.remainder(traj["yaw"][-1] - 1.57, 2 * math.pi)) < 1e-4
    assert STATS_KEYS <= set(res["stats"]) and res["stats"]["trajectory_source"] == "search"
    assert res["stats"]["min_clearance_m"] >= 0.05 - 0.02


def test_plan_default_runs_the_optimizer_or_says_why_not(map_yaml, capsys, tmp_path):
    out_file, png = tmp_path / "plan.json", tmp_path / "plan.png"
    code, out, err = run(capsys, "--map", map_yaml, "--start", 1, 2, 0, "--goal", 7, 1, 0, "--out", out_file,
                         "--plot", png)
    assert code == 0 and out == "" and "ok" in err
    res = json.loads(out_file.read_text())
    st = res["stats"]
    assert st["trajectory_source"] in ("optimizer", "search")
    if st["trajectory_source"] == "search":
        assert "optimizer_note" in st  # the fallback is stated
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_plan_no_yaw_follows_travel(map_yaml, capsys):
    code, out, _ = run(capsys, "--map", map_yaml, "--start", 1, 1, 0, "--goal", 7, 2.3, 0, "--no-optimize", "--no-yaw",
                       "--dt", 0.02)
    assert code == 0
    tr = json.loads(out)["trajectory"]
    vx, vy, yaw = (np.array(tr[k]) for k in ("vx", "vy", "yaw"))
    moving = np.hypot(vx, vy) > 0.2
    err = np.abs(np.angle(np.exp(1j * (yaw[moving] - np.arctan2(vy[moving], vx[moving])))))
    assert np.median(err) < 0.05


@pytest.mark.parametrize("goal,reason", [((7.5, 3.5, 0), "goal_unreachable"), ((4.0, 2.0, 0), "goal_in_collision"),
                                         ((20.0, 2.0, 0), "goal_outside_map")])
def test_plan_no_plan_exits_1_with_reason(map_yaml, capsys, goal, reason):
    code, out, _ = run(capsys, "--map", map_yaml, "--start", 1, 2, 0, "--goal", *goal, "--no-optimize")
    assert code == 1
    res = json.loads(out)
    assert not res["ok"] and res["reason"] == reason and res["trajectory"] is None and res["message"]


def test_plan_bad_input_exits_2(map_yaml, capsys, tmp_path):
    code, _, err = run(capsys, "--map", tmp_path / "nope.yaml", "--start", 1, 2, 0, "--goal", 7, 2, 0)
    assert code == 2 and "cannot read" in err
    code, _, err = run(capsys, "--map", map_yaml, "--start", 1, "nan", 0, "--goal", 7, 2, 0)
    assert code == 2 and "finite" in err
    bad = tmp_path / "bad_params.yaml"
    bad.write_text("planner:\n  ros__parameters:\n    search_v_ref: fast\n")
    code, _, err = run(capsys, "--map", map_yaml, "--start", 1, 2, 0, "--goal", 7, 2, 0, "--params", bad)
    assert code == 2 and "search_v_ref" in err
    with pytest.raises(SystemExit) as exc:  # argparse: malformed command line
        main(["--map", str(map_yaml), "--start", "1", "2"])
    assert exc.value.code == 2


def test_plan_as_a_process(map_yaml):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    ok = subprocess.run([sys.executable, "-m", "agile_nav.planning.cli", "--map", str(map_yaml), "--start", "1", "2",
                         "0", "--goal", "7", "2", "0", "--no-optimize"], capture_output=True, text=True, env=env,
                        timeout=120)
    assert ok.returncode == 0 and json.loads(ok.stdout)["ok"]
    bad = subprocess.run([sys.executable, "-m", "agile_nav.planning.cli", "--map", str(map_yaml)],
                         capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 2 and "required" in bad.stderr
