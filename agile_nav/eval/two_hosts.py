"""The paper's two-computer split for a mission: a "robot" host (sim, controller, recorder, and the
harness's monitor and goal sender, as an operator at the robot) and a "planning" host (odometry,
mapping, planner), each a Linux network namespace, joined by a veth pair. DDS discovers across it
with ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET. Fast DDS keeps shared memory for participants of one
namespace only (measured: with it allowed, 118 messages of 10 kB put 1.26 MB through the veth), so what
crosses between the hosts crosses the link; `link_bytes()` shows it.

Link faults: `netem` (`tc qdisc add dev <veth> root netem ...` on the veth end that sends to the faulted
host) where the kernel has the netem qdisc; `link_faults` (dropping and delaying chosen topics inside
the receiving nodes, see agile_nav.nodes.common.LinkFaultConfig) everywhere.
Needs root and iproute2 (`ip`); imports no rclpy.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import dataclass

HOSTS = ("robot", "planning")
HOST_OF = {"sim": "robot", "controller": "robot", "recorder": "robot", "monitor": "robot",
           "send_goal": "robot", "odometry": "planning", "mapping": "planning", "planner": "planning"}
# the receiving nodes whose subscriptions can drop and delay messages (agile_nav.nodes.common.subscribe)
FAULTABLE = ("controller", "odometry", "mapping", "planner")
PREFIX = "agn"  # namespace names: agn<pid>r, agn<pid>p
SUBNET = "10.77.0"
LINK_FAULT_KEYS = {"topics": "link_fault_topics", "drop": "link_fault_drop", "delay": "link_fault_delay"}


class TwoHostsError(RuntimeError):
    """Why the split cannot be made here (no root, no `ip`, no netem)."""


def can_make_namespaces() -> str:
    """'' when network namespaces can be made here, else why not."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "iproute2 (`ip`) is not installed"
    return ""


def _ip(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    cmd = (["ip", "netns", "exec", ns] if ns else []) + list(args)
    r = subprocess.run(cmd, capture_output=True, text=True)
    if check and r.returncode != 0:
        raise TwoHostsError(f"`{' '.join(cmd)}` failed: {r.stderr.strip() or r.stdout.strip()}")
    return r


def parse_link_faults(spec: str) -> dict[str, str]:
    """`topics=/points,/odom drop=0.01 delay=0.005` -> the receiving nodes' parameters
    {link_fault_topics: ..., ...}; ValueError on an unknown key or a malformed item. Values are checked
    by the nodes (range errors stop them at start-up with exit 2)."""
    out = {}
    for item in spec.split():
        key, sep, value = item.partition("=")
        if not sep or key not in LINK_FAULT_KEYS or not value:
            raise ValueError(f"--link-faults: {item!r} is not one of "
                             f"{', '.join(k + '=...' for k in LINK_FAULT_KEYS)}")
        out[LINK_FAULT_KEYS[key]] = value
    if "link_fault_topics" not in out:
        raise ValueError("--link-faults needs topics=/a,/b (the topics whose messages are dropped and delayed)")
    return out


def fault_hosts(where: str) -> tuple[str, ...]:
    return HOSTS if where == "both" else (where,)


@dataclass
class TwoHosts:
    """The two namespaces of one mission, named by `tag` (the harness's pid) so that two missions never
    share one. `up()` makes them, `down()` removes them (idempotent)."""
    tag: str

    def ns(self, host: str) -> str:
        return f"{PREFIX}{self.tag}{host[0]}"

    def dev(self, host: str) -> str:
        return f"veth_{host[:5]}"

    def address(self, host: str) -> str:
        return f"{SUBNET}.{1 + HOSTS.index(host)}"

    def up(self) -> None:
        why = can_make_namespaces()
        if why:
            raise TwoHostsError(why)
        remove_stale()
        self.down()
        try:
            for h in HOSTS:
                _ip("ip", "netns", "add", self.ns(h))
            r, p = HOSTS
            _ip("ip", "link", "add", self.dev(r), "netns", self.ns(r), "type", "veth",
                "peer", "name", self.dev(p), "netns", self.ns(p))
            for h in HOSTS:
                ns = self.ns(h)
                _ip("ip", "link", "set", "lo", "up", ns=ns)
                _ip("ip", "addr", "add", f"{self.address(h)}/24", "dev", self.dev(h), ns=ns)
                _ip("ip", "link", "set", self.dev(h), "up", ns=ns)
                # DDS discovery is multicast (239.255.0.1): without a route for it the send fails
                _ip("ip", "route", "add", "224.0.0.0/4", "dev", self.dev(h), ns=ns)
        except Exception:
            self.down()
            raise

    def down(self) -> None:
        for h in HOSTS:  # deleting a namespace deletes its veth end, and with it the pair
            _ip("ip", "netns", "delete", self.ns(h), check=False)

    def exists(self) -> bool:
        names = _ip("ip", "netns", "list", check=False).stdout
        return any(re.match(rf"{self.ns(h)}\b", line) for h in HOSTS for line in names.splitlines())

    def wrap(self, host: str, cmd: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns(host), *cmd]

    def netem(self, spec: str, to_hosts: tuple[str, ...]) -> None:
        """Impair the link towards each host in `to_hosts`: netem on the egress of the other veth end.
        TwoHostsError, saying so, when the kernel has no netem qdisc."""
        for h in to_hosts:
            sender = HOSTS[1 - HOSTS.index(h)]
            r = _ip("tc", "qdisc", "add", "dev", self.dev(sender), "root", "netem", *spec.split(),
                    ns=self.ns(sender), check=False)
            if r.returncode != 0:
                msg = (r.stderr or r.stdout).strip()
                if "unknown" in msg.lower() and "qdisc" in msg.lower():
                    raise TwoHostsError(f"--netem: this kernel has no netem qdisc (tc says: {msg}); "
                                        "use --link-faults, which drops and delays in the receiving nodes")
                raise TwoHostsError(f"--netem {spec!r}: tc failed: {msg}")

    def link_bytes(self) -> dict[str, int]:
        """Bytes each host's veth end has received so far (what crossed the link)."""
        out = {}
        for h in HOSTS:
            txt = _ip("cat", f"/sys/class/net/{self.dev(h)}/statistics/rx_bytes", ns=self.ns(h),
                      check=False).stdout.strip()
            out[h] = int(txt) if txt.isdigit() else -1
        return out


def env(base: dict | None = None) -> dict[str, str]:
    """The environment of a node on either host: discovery over the subnet (LOCALHOST would never
    leave the namespace)."""
    e = dict(os.environ if base is None else base)
    e["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    e.pop("ROS_STATIC_PEERS", None)
    return e


def remove_stale() -> list[str]:
    """Delete namespaces of earlier missions whose harness process is gone (killed with SIGKILL)."""
    names = _ip("ip", "netns", "list", check=False).stdout.split()
    gone = []
    for name in names:
        m = re.fullmatch(rf"{PREFIX}(\d+)[rp]", name)
        if m and not os.path.exists(f"/proc/{m.group(1)}"):
            _ip("ip", "netns", "delete", name, check=False)
            gone.append(name)
    return gone
