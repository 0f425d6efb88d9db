"""The closed-loop mission behind `scripts/demo.sh`: start every node with `ros2 run`, wait until each
reports on /diagnostics, send the goal, watch, stop cleanly, record, report.

    python -m agile_nav.eval.mission [--world corridor] [--goal X Y YAW]
        [--state-source ground_truth|odometry] [--controller-state ground_truth|estimator]
        [--planner full|search-only|no-yaw]
        [--timeout SIM_SECONDS] [--wall-timeout SECONDS] [--out DIR] [--known-map] [--realtime]

Stops on: goal reached, fall, collision, planner failure, timeout. The recorder is stopped with
SIGINT first so its bag closes; every node is stopped (SIGINT, then SIGKILL) also on Ctrl-C or an
error. Exit 0 only when the goal was reached without fall or collision.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
NODES = ("sim", "controller", "odometry", "mapping", "planner", "recorder")
PLANNER_MODES = {"full": (True, True), "search-only": (False, True), "no-yaw": (True, False)}


@dataclass
class Status:
    sim_time: float = 0.0
    rtf: float = float("nan")
    pose: tuple | None = None
    planner_state: str = "-"
    planner_reason: str = ""
    planner_goal: str = ""  # the goal the planner holds; "-" once it gave it up
    fallen: bool = False
    collisions: int = 0
    seen: dict = field(default_factory=dict)  # node -> level of its latest diagnostic


def ros2run_cmd(exe: str, *args: str, params: list[str] = (), param_file: str | None = None,
                overlays: list[str] = ()) -> list[str]:
    cmd = [str(ROOT / "scripts/ros2run"), "agile_nav", exe, *args]
    ros = []
    for f in ([param_file] if param_file else []) + list(overlays):  # later files win
        ros += ["--params-file", f]
    for p in params:
        ros += ["-p", p]
    return cmd + (["--ros-args", *ros] if ros else [])


def config_file(name: str) -> str | None:
    from agile_nav.params import config_path
    p = config_path(name)
    return str(p) if p.exists() else None


def overlay_nodes(path: str | os.PathLike) -> list[str]:
    """The nodes a parameter overlay (a ros__parameters YAML such as `identify --out`'s) sets; a clear
    error when it is not one."""
    import yaml
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ValueError(f"parameter overlay {path}: {e}") from None
    if not isinstance(doc, dict) or not doc or not all(
            isinstance(v, dict) and isinstance(v.get("ros__parameters"), dict) for v in doc.values()):
        raise ValueError(f"parameter overlay {path}: expected '<node>: {{ros__parameters: {{...}}}}' entries")
    return list(doc)


def resolve_overlay(arg: str | None) -> str | None:
    """--overlay: 'auto' (default) applies config/identified.yaml when it exists (what `identify --out
    config/identified.yaml` writes), 'none' applies nothing, else the file given."""
    from agile_nav.params import config_path
    if arg in (None, "auto"):
        p = config_path("identified")
        return str(p) if p.exists() else None
    if arg == "none":
        return None
    if not Path(arg).is_file():
        raise FileNotFoundError(f"--overlay {arg}: no such file")
    return str(Path(arg).resolve())


def graph_parameters(world, *, start=None, state_source="ground_truth", controller_state="ground_truth",
                     planner="full", realtime=False, static_map: str | None = None,
                     bag: str | None = None, world_arg: str | None = None) -> dict[str, dict]:
    """Each node's parameters for a mission in `world` (a World; `world_arg` is what the sim is given,
    its name or YAML path, default the name), on top of its config/<node>.yaml: what `scripts/demo.sh`
    and `launch/navigation.launch.py` both start. Values are plain Python."""
    from agile_nav.robot.model import STANDING_HEIGHT
    optimize, plan_yaw = PLANNER_MODES[planner]
    sx, sy, syaw = (float(v) for v in (start if start else world.start))
    xmin, ymin, xmax, ymax = world.bounds  # the map grid covers the world, with a margin
    odom_topic = "/ground_truth/odom" if state_source == "ground_truth" else "/odom"
    return {
        # lockstep: sim time waits for the controller's command and the followers (reproducible);
        # realtime: the sim runs on the wall clock and every node must keep up, as on a robot
        "sim": {"world": world_arg or world.name, "lockstep": not realtime,
                # the controller starts after the other nodes are up: hold time for it as long as they may take
                **({"real_time_factor": 1.0, "wait_for_controller": True, "lockstep_start_timeout": 600.0}
                   if realtime else {}),
                **({"use_world_start": False, "start": [sx, sy, syaw]} if start else {})},
        # the controller balances on controller_state: the sim's ground truth or the leg + IMU estimate;
        # state_source chooses what mapping and planning navigate on
        # its own frame is the planner's when both are the sim's: no alignment (and no second 500 Hz reader)
        # running free, a step answers the newest state (a queue would hand it ever older ones)
        "controller": {"state_source": controller_state, "initial_pose": [sx, sy, syaw],
                       **({"state_queue_depth": 1} if realtime else {}),
                       **({} if controller_state == state_source == "ground_truth" else {"nav_odom_topic": odom_topic})},
        "odometry": {"initial_pose": [sx, sy, STANDING_HEIGHT, 0.0, 0.0, syaw]},
        "mapping": {"odom_topic": odom_topic, "bounds": [xmin - 1.0, ymin - 1.0, xmax + 1.0, ymax + 1.0]},
        "planner": {**({"static_map": static_map} if static_map else {}), "odom_topic": odom_topic,
                    "replanner_optimize": optimize, "replanner_plan_yaw": plan_yaw},
        "recorder": {**({"output": bag} if bag else {}), "use_sim_time": True},
    }


def _ros_value(v) -> str:
    return str(v).lower() if isinstance(v, bool) else (f"[{', '.join(_ros_value(x) for x in v)}]"
                                                      if isinstance(v, (list, tuple)) else str(v))


RT_NODES = {"controller": 0, "sim": 1}  # --rt-priority: node -> offset above PRIO (the sim paces the world)


def rt_priority_unavailable(prio: int) -> str:
    """Why SCHED_FIFO at prio .. prio + 1 cannot be used here ('' when it can)."""
    top = max(RT_NODES.values())
    if not 2 <= prio <= os.sched_get_priority_max(os.SCHED_FIFO) - top:
        return f"needs 2..{os.sched_get_priority_max(os.SCHED_FIFO) - top} (1 is the other nodes')"
    if shutil.which("chrt") is None:
        return "chrt (util-linux) not found"
    r = subprocess.run(["chrt", "-f", str(prio + top), "true"], capture_output=True, text=True)
    return "" if r.returncode == 0 else f"SCHED_FIFO refused ({r.stderr.strip() or r.returncode}): needs root or CAP_SYS_NICE"


def rt_policy(name: str, prio: int) -> tuple[str, int]:
    """chrt's policy flag and the priority of node `name` under --rt-priority PRIO."""
    return ("-f", prio + RT_NODES[name]) if name in RT_NODES else ("-r", 1)


def node_commands(a, world, out: Path) -> dict[str, list[str]]:
    params = graph_parameters(
        world, start=a.start, state_source=a.state_source, controller_state=a.controller_state,
        planner=a.planner, realtime=a.realtime, bag=str(out / "bag"), world_arg=a.world,
        static_map=str(world.write_nav2_map(out / "known_map.yaml")) if a.known_map else None)
    # the user's NAME:=VALUE, last, so they win
    extra = {"sim": a.sim_param, "planner": a.planner_param, "controller": a.controller_param}
    if getattr(a, "control_dt", None):  # one period for both ends of the loop (before the user's NAME:=VALUE)
        extra = {**extra, **{n: [f"control_dt:={a.control_dt}"] + list(extra[n]) for n in ("sim", "controller")}}
    overlay = getattr(a, "overlay_file", None)
    overlaid = overlay_nodes(overlay) if overlay else []
    return {name: ros2run_cmd(name, param_file=config_file(name), overlays=[overlay] if name in overlaid else [],
                              params=[f"{k}:={_ros_value(v)}" for k, v in p.items()] + list(extra.get(name, [])))
            for name, p in params.items()}


# ------------------------------------------------------------ --two-hosts, --netem, --link-faults
def add_two_hosts_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--two-hosts", action="store_true",
                   help="the paper's two computers: sim, controller, recorder (and this harness's monitor and "
                        "goal) in a 'robot' network namespace, odometry, mapping, planner in a 'planning' one, "
                        "joined by a veth pair; DDS discovers across it (needs root and iproute2)")
    p.add_argument("--netem", metavar="SPEC",
                   help="with --two-hosts: `tc qdisc add dev <veth> root netem SPEC` on the link into "
                        "--fault-host, e.g. 'delay 5ms 2ms loss 1%%' (where the kernel has netem)")
    p.add_argument("--link-faults", metavar="SPEC",
                   help="drop and delay messages inside the receiving nodes of --fault-host (test-only node "
                        "parameters; works without netem), e.g. 'topics=/points,/imu drop=0.01 delay=0.005'")
    p.add_argument("--fault-host", choices=["planning", "robot", "both"], default="planning",
                   help="whose inputs --netem and --link-faults impair (default: the planning host's)")


def check_two_hosts_arguments(p: argparse.ArgumentParser, a) -> None:
    from agile_nav.eval import two_hosts
    if a.netem and not a.two_hosts:
        p.error("--netem needs --two-hosts (it shapes the link between the two hosts)")
    why = two_hosts.can_make_namespaces() if a.two_hosts else ""
    if why:
        p.error(f"--two-hosts: {why}")
    try:
        a.link_fault_params = two_hosts.parse_link_faults(a.link_faults) if a.link_faults else {}
    except ValueError as e:
        p.error(str(e))


def two_hosts_up(a):
    """--two-hosts: the two namespaces made (--netem applied), the environment set for discovery across
    them, their removal registered for any exit; None without --two-hosts."""
    if not getattr(a, "two_hosts", False):
        return None
    import atexit
    from agile_nav.eval import two_hosts
    hosts = two_hosts.TwoHosts(str(os.getpid()))  # one mission, one pair of namespaces
    hosts.up()
    atexit.register(hosts.down)  # also when the harness dies of an exception or a signal
    if a.netem:
        try:
            hosts.netem(a.netem, two_hosts.fault_hosts(a.fault_host))
        except two_hosts.TwoHostsError:
            hosts.down()
            raise
    os.environ.update(two_hosts.env())
    print(f"[mission] two hosts: robot {hosts.ns('robot')} ({hosts.address('robot')}: sim, controller, recorder, "
          f"monitor) <-> planning {hosts.ns('planning')} ({hosts.address('planning')}: odometry, mapping, planner)"
          + (f"; netem '{a.netem}' into {a.fault_host}" if a.netem else ""), flush=True)
    return hosts


def on_host(a, hosts, name: str, cmd: list[str]) -> list[str]:
    """Node `name`'s command run on its host (unchanged without --two-hosts), with the --link-faults
    parameters when it receives on the faulted host."""
    from agile_nav.eval import two_hosts
    host = two_hosts.HOST_OF[name]
    faults = getattr(a, "link_fault_params", {})
    if faults and name in two_hosts.FAULTABLE and host in two_hosts.fault_hosts(a.fault_host):
        cmd = cmd + ([] if "--ros-args" in cmd else ["--ros-args"]) + [
            x for k, v in faults.items() for x in ("-p", f"{k}:={v}")]
    return hosts.wrap(host, cmd) if hosts is not None else cmd


def two_hosts_down(hosts) -> None:
    """What crossed the link, then the namespaces removed."""
    if hosts is None:
        return
    rx = hosts.link_bytes()
    print(f"[mission] link: robot host received {rx['robot'] / 1e6:.1f} MB, planning host "
          f"{rx['planning'] / 1e6:.1f} MB", flush=True)
    hosts.down()


class Mission:
    def __init__(self, a):
        from agile_nav.sim.world import World
        self.a = a
        self.world = World.load(a.world)
        self.goal = tuple(a.goal) if a.goal else tuple(self.world.goal)
        self.out = Path(a.out or ROOT / "runs" / f"{self.world.name}_{time.strftime('%Y%m%d_%H%M%S')}")
        if (self.out / "bag").exists():
            raise FileExistsError(f"{self.out / 'bag'} exists already; choose another --out "
                                  "(a recorded mission is never overwritten)")
        self.procs: dict[str, subprocess.Popen] = {}
        self.status = Status()
        self._lock = threading.Lock()
        self.hosts = two_hosts_up(a)  # last: nothing after it can fail and leave the namespaces

    # ------------------------------------------------------------ processes
    def start_nodes(self, names=None):
        """Start the graph's nodes (`names`: only those)."""
        (self.out / "logs").mkdir(parents=True, exist_ok=True)
        for name, cmd in node_commands(self.a, self.world, self.out).items():
            if names is not None and name not in names:
                continue
            if name in RT_NODES and getattr(self.a, "rt_priority", 0):
                cmd = ["chrt", *map(str, rt_policy(name, self.a.rt_priority))] + cmd
            cmd = on_host(self.a, self.hosts, name, cmd)
            log = open(self.out / "logs" / f"{name}.log", "w")
            log.write(" ".join(cmd) + "\n")
            log.flush()
            self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                                start_new_session=True)

    def stop_nodes(self):
        rec = self.procs.get("recorder")
        if rec is not None and rec.poll() is None:
            os.killpg(rec.pid, signal.SIGINT)  # first, so the bag closes with everything in it
            try:
                rec.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(rec.pid, signal.SIGKILL)
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        end = time.monotonic() + 10
        for name, p in self.procs.items():
            try:
                p.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        two_hosts_down(self.hosts)
        self.hosts = None

    def dead_nodes(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    # ------------------------------------------------------------ the graph's status
    def attach(self):
        """Start the `monitor` node; a thread folds its JSON status lines into self.status."""
        log = open(self.out / "logs" / "monitor.log", "w")
        self.monitor = subprocess.Popen(on_host(self.a, self.hosts, "monitor", ros2run_cmd("monitor", "--period", "0.1")),
                                        stdout=subprocess.PIPE,
                                        stderr=log, text=True, start_new_session=True)
        self.procs["monitor"] = self.monitor
        threading.Thread(target=self._read_monitor, daemon=True).start()

    def _read_monitor(self):
        st = self.status
        for line in self.monitor.stdout:
            try:
                d = json.loads(line)
            except ValueError:
                continue
            with self._lock:
                st.sim_time, st.pose, st.seen = d["sim_time"], d["pose"], d["seen"]
                st.rtf = d["rtf"] if d["rtf"] is not None else float("nan")
                st.planner_state, st.planner_reason = d["planner_state"], d["planner_reason"]
                st.planner_goal = d.get("planner_goal", "")
                st.fallen, st.collisions = d["fallen"], d["collisions"]

    def spin(self, seconds: float):
        time.sleep(seconds)

    def raise_priorities(self, prio: int) -> None:
        """--rt-priority for the nodes running now: every thread of every process of each node's group."""
        for name, proc in self.procs.items():
            pids = subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True, text=True).stdout.split()
            for pid in pids:
                policy, level = rt_policy(name, prio)
                r = subprocess.run(["chrt", "-a", policy, "-p", str(level), pid], capture_output=True, text=True)
                if r.returncode != 0 and Path(f"/proc/{pid}").exists():
                    print(f"[mission] --rt-priority: {name} (pid {pid}): {r.stderr.strip()}", flush=True)
        print(f"[mission] real-time priorities: sim FIFO {prio + RT_NODES['sim']}, controller FIFO "
              f"{prio + RT_NODES['controller']}, the other nodes RR 1", flush=True)

    def wait_ready(self, timeout: float, names=NODES) -> list[str]:
        """Nodes (of `names`) that have not said anything but 'starting' (STALE) on /diagnostics by the timeout."""
        end = time.monotonic() + timeout
        pending = list(names)
        while time.monotonic() < end and pending:
            self.spin(0.2)
            pending = [n for n in names if self.status.seen.get(n, 3) == 3]
            if self.dead_nodes():
                return pending
        return pending

    def progress(self) -> str:
        st, (gx, gy, gyaw) = self.status, self.goal
        if st.pose:
            d = math.hypot(st.pose[0] - gx, st.pose[1] - gy)
            dyaw = abs((st.pose[2] - gyaw + math.pi) % (2 * math.pi) - math.pi)
            where = f"to goal {d:6.2f} m {dyaw:5.2f} rad"
        else:
            where = "to goal   -"
        return (f"t_sim {st.sim_time:7.2f} s | RTF {st.rtf:4.2f} | {where} | planner {st.planner_state}"
                f"{' (' + st.planner_reason + ')' if st.planner_state == 'failed' else ''}")

    def run(self) -> tuple[str, bool]:
        a = self.a
        tty = sys.stdout.isatty()
        # --realtime: the controller starts once the others are up, as a robot's control is switched on
        # when its computers are; the sim holds time until its first command, so nothing falls meanwhile
        # (a robot standing under real-time control while the other nodes start starved them of the cores)
        first = [n for n in NODES if not (a.realtime and n == "controller")]
        self.start_nodes(first)
        self.attach()
        # (the planner reports on its sim-time cycle, which waits for sim time to run: judged with the controller)
        pending = self.wait_ready(a.ready_timeout, [n for n in first if len(first) == len(NODES) or n != "planner"])
        if not pending and len(first) < len(NODES):
            if a.rt_priority:  # the controller itself starts under SCHED_FIFO (start_nodes)
                self.raise_priorities(a.rt_priority)
            self.start_nodes(["controller"])
            pending = self.wait_ready(a.ready_timeout)
        elif not pending and a.rt_priority:
            self.raise_priorities(a.rt_priority)
        dead = self.dead_nodes()
        if dead:
            return f"node(s) exited during start-up: {', '.join(dead)} (see {self.out / 'logs'})", False
        if pending:
            return f"node(s) not ready within {a.ready_timeout:g} s: {', '.join(pending)}", False
        print(f"[mission] all nodes ready; goal {self.goal} in world '{self.world.name}'", flush=True)
        gx, gy, gyaw = self.goal
        r = subprocess.run(on_host(a, self.hosts, "send_goal", [
                               str(ROOT / "scripts/ros2run"), "agile_nav", "send_goal", f"{gx}", f"{gy}",
                               f"{gyaw}", "--timeout", "30", "--wait-for", "planner,recorder"]),
                           capture_output=True, text=True)
        if r.returncode != 0:
            return f"send_goal failed: {r.stderr.strip()}", False
        t_goal = self.status.sim_time
        wall_end = time.monotonic() + a.wall_timeout
        last_print = 0.0
        failed_since = None
        while True:
            self.spin(0.1)
            st = self.status
            now = time.monotonic()
            if now - last_print > (0.5 if tty else 10.0):
                line = self.progress()
                print(("\r" + line.ljust(100)) if tty else "[mission] " + line, end="" if tty else "\n",
                      flush=True)
                last_print = now
            if st.fallen:
                outcome = ("the robot fell", False)
                break
            if st.collisions > 0:
                outcome = (f"collision with an obstacle ({st.collisions})", False)
                break
            if st.planner_state == "reached" and st.pose is not None:
                outcome = ("goal reached", True)
                break
            if st.planner_state == "failed":
                # failed with the goal still held is the planner retrying (replanner_retry_time); its own
                # give-up ends the mission, or --fail-grace when given
                failed_since = failed_since or st.sim_time
                gave_up = st.planner_goal == "-"
                if gave_up or (a.fail_grace is not None and st.sim_time - failed_since > a.fail_grace):
                    outcome = (f"planner failed: {st.planner_reason}", False)
                    break
            else:
                failed_since = None
            if st.sim_time - t_goal > a.timeout:
                outcome = (f"timeout: {a.timeout:g} s of sim time", False)
                break
            if now > wall_end:
                outcome = (f"wall-clock timeout: {a.wall_timeout:g} s", False)
                break
            dead = self.dead_nodes()
            if dead:
                outcome = (f"node(s) died: {', '.join(dead)} (see {self.out / 'logs'})", False)
                break
        if tty:
            print()
        print("[mission] " + self.progress(), flush=True)
        return outcome



def parse_args(argv):
    p = argparse.ArgumentParser(prog="demo.sh", description="agile_nav closed-loop navigation mission")
    p.add_argument("--world", default="corridor", help="world name in config/worlds or a YAML path")
    p.add_argument("--goal", nargs=3, type=float, metavar=("X", "Y", "YAW"),
                   help="goal pose (default: the world's goal)")
    p.add_argument("--start", nargs=3, type=float, metavar=("X", "Y", "YAW"),
                   help="start pose of the robot, given to the sim, the odometry and the controller's estimator "
                        "together (default: the world's start)")
    # the defaults stay on the sim's state until the estimated one is as safe (README, Known limitations)
    p.add_argument("--state-source", choices=["odometry", "ground_truth"], default="ground_truth",
                   help="pose that mapping and planning navigate on: KISS-ICP's /odom (what a robot knows) or the "
                        "sim's ground truth (default, standing in for a perfect localiser)")
    p.add_argument("--controller-state", choices=["estimator", "ground_truth"], default="ground_truth",
                   help="state the controller balances on: the leg + IMU estimator (what a robot knows) or the "
                        "sim's ground truth (default)")
    p.add_argument("--planner", choices=list(PLANNER_MODES), default="full",
                   help="full (NO-T), search-only (KD-T) or no-yaw (NOY-T)")
    p.add_argument("--timeout", type=float, default=120.0, help="sim seconds from the goal (default 120)")
    p.add_argument("--wall-timeout", type=float, default=3600.0, help="wall-clock seconds (default 3600)")
    p.add_argument("--ready-timeout", type=float, default=90.0, help="wall seconds for nodes to come up")
    p.add_argument("--fail-grace", type=float, default=None,
                   help="sim seconds the planner may stay failed (retrying) before the mission stops (default: "
                        "until the planner gives the goal up itself, after its replanner_retry_time)")
    p.add_argument("--out", help="output directory (default runs/<world>_<time>)")
    p.add_argument("--planner-param", nargs="*", default=[], metavar="NAME:=VALUE",
                   help="extra planner parameters, e.g. search_v_ref:=1.5")
    p.add_argument("--known-map", action="store_true",
                   help="give the planner the world's own map (a known environment) instead of /map")
    p.add_argument("--realtime", action="store_true",
                   help="no lockstep: the sim runs at real time and no node is waited for (missed deadlines "
                        "are counted on /diagnostics and in the report)")
    p.add_argument("--control-dt", type=float, default=None, metavar="SECONDS",
                   help="control period of the sim's state/command loop and of the controller together (their "
                        "control_dt; default theirs, 0.002 s = 500 Hz); --realtime on 2 cores needs 0.004 (250 Hz), "
                        "as a 500 Hz step does not fit there (README, Known limitations)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="PRIO",
                   help="once every node is up, run the controller (PRIO) and the sim (PRIO + 1) under "
                        "SCHED_FIFO, as a robot runs its control loop, and the other nodes under SCHED_RR at "
                        "priority 1, below them but above every other job on this machine, as on a robot's own "
                        "computer (2-98; 0: off; needs root or CAP_SYS_NICE). All nodes at one real-time priority would be worse than none: a "
                        "KISS-ICP scan then runs a whole time slice before the controller gets the core back")
    p.add_argument("--sim-param", nargs="*", default=[], metavar="NAME:=VALUE",
                   help="extra sim parameters, e.g. lidar_rays:=20000")
    p.add_argument("--controller-param", nargs="*", default=[], metavar="NAME:=VALUE",
                   help="extra controller parameters, e.g. mpc_mode:=threaded")
    p.add_argument("--overlay", default="auto", metavar="FILE|auto|none",
                   help="parameter overlay on top of config/<node>.yaml, e.g. what `identify --out` wrote; "
                        "auto (default): config/identified.yaml when it exists")
    add_two_hosts_arguments(p)
    a = p.parse_args(argv)
    check_two_hosts_arguments(p, a)
    try:
        a.overlay_file = resolve_overlay(a.overlay)
        if a.overlay_file:
            overlay_nodes(a.overlay_file)
    except (OSError, ValueError) as e:
        p.error(str(e))
    if a.control_dt is not None and not (0 < a.control_dt <= 0.02 and abs(a.control_dt * 1e3 - round(a.control_dt * 1e3)) < 1e-9):
        p.error(f"--control-dt {a.control_dt}: needs a whole number of the sim's 1 ms physics steps, at most 0.02 s")
    if a.rt_priority:
        why = rt_priority_unavailable(a.rt_priority)
        if why:
            p.error(f"--rt-priority {a.rt_priority}: {why}")
    for name in ("goal", "start"):
        if getattr(a, name) and not all(math.isfinite(v) for v in getattr(a, name)):
            p.error(f"--{name} needs finite numbers")
    return a


def recover_killed_bag(bag: Path) -> str | None:
    """A bag directory without metadata.yaml is one whose recorder was killed: rebuild it so that the
    report can read it. Returns what to tell the user (None: nothing to recover)."""
    if not bag.is_dir() or (bag / "metadata.yaml").exists():
        return None
    from agile_nav.bag_reindex import reindex
    try:
        r = reindex(bag)
    except Exception as e:
        return f"the recorder was killed and its bag {bag} could not be reindexed: {e}"
    return f"bag reindexed after the recorder was killed: {r.messages} messages"


def claim_domain():
    """Unless ROS_DOMAIN_ID is set: take a free domain (domain_coordinator's lock, held until `release`
    is called), so missions running at the same time on one machine never share one. Returns `release`."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if "ROS_DOMAIN_ID" in os.environ:
        return lambda: None
    try:
        from domain_coordinator import domain_id
        cm = domain_id()
        os.environ["ROS_DOMAIN_ID"] = str(cm.__enter__())
        return lambda: cm.__exit__(None, None, None)
    except Exception:
        os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 100)
        return lambda: None


def main(argv=None) -> int:
    a = parse_args(sys.argv[1:] if argv is None else argv)
    release_domain = claim_domain()
    try:
        m = Mission(a)
    except Exception as e:
        print(f"[mission] {e}", file=sys.stderr)
        release_domain()
        return 2
    print(f"[mission] world {m.world.name}, planner {a.planner}, state from {a.state_source}; "
          f"output in {m.out} (ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']})", flush=True)
    if a.overlay_file:
        print(f"[mission] parameter overlay {a.overlay_file} for {', '.join(overlay_nodes(a.overlay_file))}", flush=True)
    interrupted = {"sig": None}

    def on_signal(signum, frame):
        interrupted["sig"] = signum
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_signal)
    # Ctrl-C stops the mission cleanly even when started from a shell's background job, which inherits
    # SIGINT ignored (Python then installs no KeyboardInterrupt handler of its own)
    signal.signal(signal.SIGINT, on_signal)
    outcome, ok = "not started", False
    try:
        outcome, ok = m.run()
    except KeyboardInterrupt:
        outcome, ok = "interrupted", False
    except Exception as e:
        outcome, ok = f"error: {type(e).__name__}: {e}", False
    finally:
        print(f"[mission] stopping: {outcome}", flush=True)
        m.stop_nodes()
        release_domain()
    bag = m.out / "bag"
    note = recover_killed_bag(bag)
    if note:
        print(f"[mission] {note}", file=sys.stderr)
    if (bag / "metadata.yaml").exists():
        gx, gy, gyaw = m.goal
        r = subprocess.run([str(ROOT / "scripts/ros2run"), "agile_nav", "report", str(bag), "--world",
                            a.world, "--goal", str(gx), str(gy), str(gyaw), "--out",
                            str(m.out / "report")], text=True)
        if r.returncode != 0:
            print("[mission] report failed", file=sys.stderr)
            ok = False
        else:
            rep = json.loads((m.out / "report/report.json").read_text())
            ok = ok and bool(rep.get("success"))
    else:
        print(f"[mission] no bag was written at {bag}", file=sys.stderr)
        ok = False
    print(f"[mission] {'SUCCESS' if ok else 'FAILED'}: {outcome}; bag {bag}, report {m.out / 'report'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
