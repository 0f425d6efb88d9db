#!/usr/bin/env python3
"""A node killed and restarted mid-mission (#20, fault suite): a doorway mission through the whole graph
(`agile_nav.eval.mission`, what scripts/demo.sh runs) in which one node gets SIGKILL a few sim seconds
after the goal, stays dead for a while, and is started again with the same command (a supervisor's
respawn); for the planner the goal is sent again, as an operator would, since a new planner has none.

    scripts/fault_missions.py [--node planner|mapping] [--kill-at SIM_S] [--down WALL_S] [--min-down-sim SIM_S]
                              [--out DIR] [mission options, e.g. --world doorway --known-map --timeout 40]

Asserts the safe outcome and prints its figures as one JSON line: while the node is gone the robot
stops (how far it moved from the kill to the restart, and in the last second of the outage), no fall,
no collision, and the mission then reaches the goal or stops safely. Exit 0 when all hold.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agile_nav.eval import mission  # noqa: E402

STOPPED_SPEED = 0.05  # m/s over the outage's last second: the robot stands


class KillRestartMission(mission.Mission):
    """The mission, with `node` SIGKILLed at `kill_at` sim s after the goal and restarted `down` wall s later,
    and no sooner than `min_down_sim` sim s later: on a loaded machine the sim may run at a twentieth of
    real time, and an outage shorter than the stale-input timeout plus a stop would judge a robot still
    braking."""

    def __init__(self, a, node: str, kill_at: float, down: float, min_down_sim: float = 0.0):
        super().__init__(a)
        self.node, self.kill_at, self.down, self.min_down_sim = node, kill_at, down, min_down_sim
        self.t_goal: float | None = None
        self.killed_wall: float | None = None
        self.restarted = False
        self.trace: list[tuple[float, float, tuple]] = []  # (wall, sim, pose) while the node is gone
        self.figures: dict = {"node": node}

    def _command(self) -> list[str]:
        return mission.node_commands(self.a, self.world, self.out)[self.node]

    def dead_nodes(self) -> list[str]:
        return [n for n in super().dead_nodes() if not (n == self.node and self.killed_wall and not self.restarted)]

    def spin(self, seconds: float):
        super().spin(seconds)
        st = self.status
        if self.t_goal is None and st.planner_state not in ("-", "idle"):
            self.t_goal = st.sim_time
        if self.t_goal is None:
            return
        if self.killed_wall is None and st.sim_time - self.t_goal >= self.kill_at:
            p = self.procs[self.node]
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
            self.killed_wall = time.monotonic()
            self.figures.update(killed_at_sim=round(st.sim_time, 3), pose_at_kill=st.pose)
            print(f"[fault] {self.node} killed (SIGKILL) at sim {st.sim_time:.2f} s, pose {st.pose}", flush=True)
        elif self.killed_wall is not None and not self.restarted:
            if st.pose:
                self.trace.append((time.monotonic(), st.sim_time, tuple(st.pose)))
            if time.monotonic() - self.killed_wall >= self.down and \
                    st.sim_time - self.figures["killed_at_sim"] >= self.min_down_sim:
                self._restart()

    def _restart(self):
        self._outage_figures()
        log = open(self.out / "logs" / f"{self.node}.restart.log", "w")
        cmd = self._command()
        log.write(" ".join(cmd) + "\n")
        log.flush()
        self.procs[self.node] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.restarted = True
        print(f"[fault] {self.node} restarted at sim {self.status.sim_time:.2f} s", flush=True)
        if self.node == "planner":  # a new planner has no goal: send it again once it is up
            gx, gy, gyaw = self.goal
            r = subprocess.run([str(ROOT / "scripts/ros2run"), "agile_nav", "send_goal", f"{gx}", f"{gy}", f"{gyaw}",
                                "--timeout", "60", "--wait-for", "planner"], capture_output=True, text=True)
            self.figures["goal_resent"] = r.returncode == 0
            print(f"[fault] goal sent again: {'ok' if r.returncode == 0 else r.stderr.strip()}", flush=True)

    def _outage_figures(self):
        tr = self.trace
        if len(tr) < 2:
            return
        p0 = self.figures.get("pose_at_kill") or tr[0][2]
        moved = max(math.hypot(p[0] - p0[0], p[1] - p0[1]) for _, _, p in tr)
        last = [s for s in tr if s[1] >= tr[-1][1] - 1.0]
        (_, s0, a), (_, s1, b) = last[0], last[-1]
        speed = math.hypot(b[0] - a[0], b[1] - a[1]) / (s1 - s0) if s1 > s0 else 0.0
        self.figures.update(outage_sim_s=round(tr[-1][1] - tr[0][1], 3), outage_wall_s=round(tr[-1][0] - tr[0][0], 2),
                            moved_during_outage_m=round(moved, 3), speed_end_of_outage_mps=round(speed, 3),
                            fallen_during_outage=self.status.fallen, collisions_during_outage=self.status.collisions)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--node", choices=["planner", "mapping"], default="planner")
    p.add_argument("--kill-at", type=float, default=3.0, help="sim seconds after the goal (default 3)")
    p.add_argument("--down", type=float, default=8.0, help="wall seconds the node stays dead (default 8)")
    p.add_argument("--min-down-sim", type=float, default=5.0,
                   help="sim seconds the node stays dead at least (default 5: the planner's 2 s stale-map "
                        "timeout, a stop, and the last second over which the robot must stand)")
    a, rest = p.parse_known_args(sys.argv[1:] if argv is None else argv)
    rest = rest or ["--world", "doorway", "--known-map", "--timeout", "40"]
    ma = mission.parse_args(rest)
    release_domain = mission.claim_domain()  # a free domain: never one a mission running beside uses
    try:
        m = KillRestartMission(ma, a.node, a.kill_at, a.down, a.min_down_sim)
        try:
            outcome, reached = m.run()
        finally:
            m.stop_nodes()
    finally:
        release_domain()
    st = m.status
    f = dict(m.figures, outcome=outcome, reached=reached, fallen=st.fallen, collisions=st.collisions,
             restarted=m.restarted)
    stopped = f.get("speed_end_of_outage_mps", math.inf) <= STOPPED_SPEED
    safe = m.restarted and stopped and not st.fallen and st.collisions == 0
    f["safe"] = safe
    print(json.dumps(f), flush=True)
    return 0 if safe else 1


if __name__ == "__main__":
    sys.exit(main())
