"""What every agile_nav node shares: config dataclass -> ROS parameters, /diagnostics, main().

A node declares one parameter per field of its config dataclasses, with the field's default and its
`metadata["help"]` as description (a nested config dataclass gives dotted names, `mpc.horizon`).
`ros2 run agile_nav <node> --list-params [--ros-args ...]` prints them all, with the values in effect.
Every value is checked against its field's type and declared range (`agile_nav.params.check`): at
start-up a bad value, or a parameter given (YAML file, `-p`) that the node does not have, stops the node
with one line per problem (the closest known name for a misspelt one) and exit code 2; a bad change at
run time is refused with the reason, the node keeps its value.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import os
import random
import signal
import sys
import threading
import time
from typing import Any, Callable, Iterable, TypeVar

import numpy as np

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from geometry_msgs.msg import TransformStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Header

from agile_nav.conversions import sec_to_stamp
from agile_nav.params import (ParameterError, check, param, closest_hint, coerce_value, describe_range, leaf_fields,
                              replace_leaves)

T = TypeVar("T")

OK, WARN, ERROR, STALE = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                          DiagnosticStatus.STALE)


def _param_type(default: Any) -> int:
    if isinstance(default, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(default, int):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(default, float):
        return ParameterType.PARAMETER_DOUBLE
    if isinstance(default, str):
        return ParameterType.PARAMETER_STRING
    if isinstance(default, (list, tuple)):
        if default and isinstance(default[0], str):
            return ParameterType.PARAMETER_STRING_ARRAY
        if default and isinstance(default[0], int) and not isinstance(default[0], bool):
            return ParameterType.PARAMETER_INTEGER_ARRAY
        if default and isinstance(default[0], bool):
            return ParameterType.PARAMETER_BOOL_ARRAY
        return ParameterType.PARAMETER_DOUBLE_ARRAY
    raise TypeError(f"unsupported parameter default {default!r}")


def declare_config(node: Node, cls: type[T], prefix: str = "",
                   on_change: Callable[[T], None] | None = None) -> T:
    """Declare `prefix + name` for every parameter of `cls` (`agile_nav.params.leaves`: a nested config
    dataclass gives dotted names such as `mpc.horizon`); return the config built from their values.

    Values are type-checked by `agile_nav.params` rules (an int is accepted for a float), not by
    rclpy's strict typing, so `speed: 1` in a YAML file is taken, then checked against the field's
    range: ParameterError (every bad value, one line each) when any is wrong. A later change is refused
    with the reason when its value is bad, or when `on_change` is None (read at start-up only) or raises.
    """
    fields = {name: (value, meta) for name, value, meta in leaf_fields(cls)}
    values: dict[str, Any] = {}
    problems: list[str] = []
    for key, (default, meta) in fields.items():
        help_text, allowed = meta.get("help", ""), describe_range(meta, isinstance(default, (list, tuple)))
        if isinstance(default, (list, tuple)) and not default:
            # an empty list has no type rclpy can infer: declare it typed (rclpy forbids a type
            # together with dynamic typing)
            desc = ParameterDescriptor(description=help_text, type=_param_type(default))
        else:
            desc = ParameterDescriptor(description=help_text, dynamic_typing=True)
        desc.additional_constraints = allowed  # `ros2 param describe` shows it
        name = prefix + key
        _declared(node)[name] = (default, help_text)
        _ranges(node)[name] = allowed
        try:
            raw = node.declare_parameter(name, _ros_value(default), desc).value
            values[key] = coerce_value(name, raw if raw is not None else default, default)
        except ValueError as e:  # coerce_value's "expected a number, got 'x'"
            problems.append(str(e))
        except Exception as e:  # an override whose type rclpy cannot read
            problems.append(f"parameter {name}: {e}")
    cfg = None if problems else replace_leaves(cls(), values)
    problems = problems or check(cfg, prefix)
    if problems:
        raise ParameterError(problems, node=node.get_name())
    node._agile_configs = getattr(node, "_agile_configs", [])  # noqa: SLF001 - keep callbacks alive
    node._agile_config_types = getattr(node, "_agile_config_types", []) + [(prefix, cls)]  # noqa: SLF001

    def _validate(params: list[Parameter]) -> SetParametersResult:
        nonlocal cfg
        changes = {}
        for p in params:
            if not p.name.startswith(prefix):
                continue
            key = p.name[len(prefix):]
            if key not in fields:
                continue
            try:
                changes[key] = coerce_value(p.name, p.value, fields[key][0])
            except ValueError as e:
                return SetParametersResult(successful=False, reason=str(e))
        if changes:
            new = replace_leaves(cfg, changes)
            bad = check(new, prefix)
            if bad:
                return SetParametersResult(successful=False, reason="; ".join(bad))
            if on_change is None:
                return SetParametersResult(successful=False,
                                           reason="this parameter is read at start-up only")
            try:
                on_change(new)
            except Exception as e:  # the node says why it cannot take the value
                return SetParametersResult(successful=False, reason=str(e))
            cfg = new
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(_validate)
    node._agile_configs.append(_validate)
    return cfg


def _declared(node: Node) -> dict[str, tuple[Any, str]]:
    """name -> (default, description) of every parameter `declare_config` declared on `node`."""
    if not hasattr(node, "_agile_params"):
        node._agile_params = {}  # noqa: SLF001
    return node._agile_params


def _ranges(node: Node) -> dict[str, str]:
    """name -> what its declared range allows ("> 0"; empty: any value of its type)."""
    if not hasattr(node, "_agile_ranges"):
        node._agile_ranges = {}  # noqa: SLF001
    return node._agile_ranges


def declared_parameters(node: Node) -> dict[str, tuple[Any, str]]:
    """name -> (default, description) of the node's config parameters, in declaration order."""
    return dict(_declared(node))


def declared_configs(node: Node) -> list[tuple[str, type]]:
    """(prefix, config dataclass) of every `declare_config` call on the node."""
    return list(getattr(node, "_agile_config_types", []))


def unknown_overrides(node: Node) -> list[str]:
    """Parameters given to the node (YAML file, `-p`) that it does not declare: rclpy ignores them
    silently, so a misspelt or renamed parameter would otherwise change nothing without a word."""
    return sorted(name for name in node._parameter_overrides if not node.has_parameter(name))  # noqa: SLF001


def unknown_override_problems(node: Node) -> list[str]:
    """One line per parameter given to the node that it does not have, with the closest known name."""
    known = list(node._parameters)  # noqa: SLF001 - every declared name, rclpy's own too
    return [f"parameter {name} was given but is not a parameter of the {node.get_name()} node"
            f"{closest_hint(name, known)} (`ros2 run agile_nav {node.get_name()} {LIST_PARAMS}` lists them)"
            for name in unknown_overrides(node)]


def check_overrides(node: Node) -> None:
    """ParameterError when the node was given parameters it does not have (a misspelt key in a params
    file would otherwise be ignored without a word)."""
    problems = unknown_override_problems(node)
    if problems:
        raise ParameterError(problems, node=node.get_name())


def parameter_table(node: Node) -> str:
    """Every parameter the node declares: name, default, value in effect (when the arguments changed
    it), description. What `--list-params` prints."""
    lines = []
    ranges = _ranges(node)
    for name, (default, help_text) in declared_parameters(node).items():
        value = node.get_parameter(name).value
        value = list(value) if isinstance(value, (list, tuple)) else value
        shown = f"{name} = {_show(default)}"
        if _show(value) != _show(default):
            shown += f"  (here: {_show(value)})"
        if ranges.get(name):
            shown += f"  [{ranges[name]}]"
        lines.append(f"{shown}\n    {help_text}" if help_text else shown)
    for name in sorted(set(node._parameters) - set(declared_parameters(node))):  # noqa: SLF001 - rclpy's own
        lines.append(f"{name} = {_show(node.get_parameter(name).value)}\n    (rclpy)")
    return "\n".join(lines)


def _show(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, bool):
        return str(v).lower()
    return str(v)


LIST_PARAMS = "--list-params"


EXIT_BAD_PARAMETERS = 2  # a bad or unknown parameter stopped the node at start-up (usage error, as argparse's)


def list_parameters(factory: Callable[..., Node], args: list[str]) -> int:
    """`<node> --list-params [--ros-args ...]`: construct the node (with the given --params-file / -p),
    print its parameter table and exit without spinning; exit 2 and the problems on stderr when a value
    is bad or a given parameter unknown."""
    rclpy.init(args=[a for a in args if a != LIST_PARAMS])
    node = None
    try:
        node = factory()
        print(f"# parameters of the {node.get_name()} node: name = default  (here: value in effect)  [range]")
        print(parameter_table(node))
        check_overrides(node)
        return 0
    except ParameterError as e:
        print(f"[{e.node or _node_name(node, factory)}] {e}", file=sys.stderr)
        return EXIT_BAD_PARAMETERS
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def _node_name(node: Node | None, factory: Callable[..., Node]) -> str:
    return node.get_name() if node is not None else getattr(factory, "__name__", "node")


def _ros_value(v: Any) -> Any:
    if isinstance(v, tuple):
        return list(v)
    if isinstance(v, list) and not v:
        return Parameter.Type.DOUBLE_ARRAY  # an empty list has no inferable type
    return v


class DiagnosticsPublisher:
    """One DiagnosticStatus per node on /diagnostics, at 1 Hz and whenever `publish()` is called.

    `set(level, message, **values)` updates what the next message says; `event(...)` sets and
    publishes at once (for falls, failures, state changes).
    """

    def __init__(self, node: Node, name: str | None = None, period: float = 1.0,
                 topic: str = "/diagnostics"):
        self._node = node
        self._name = name or node.get_name()
        self._pub = node.create_publisher(DiagnosticArray, topic, 10)
        self.level, self.message, self.values = STALE, "starting", {}
        # Wall-clock timer: diagnostics must flow even when sim time stands still (lockstep stall).
        self._timer = node.create_timer(period, self.publish,
                                        clock=rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME))

    def set(self, level: int, message: str, **values: Any) -> None:
        self.level, self.message = level, message
        self.values.update(values)

    def event(self, level: int, message: str, **values: Any) -> None:
        self.set(level, message, **values)
        self.publish()

    def publish(self) -> None:
        st = DiagnosticStatus(level=self.level, name=self._name, message=self.message,
                              hardware_id="agile_nav")
        st.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in self.values.items()]
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(msg)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def diagnostic_values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def time_restarted(node: Node, last: float) -> bool:
    """A message stamped before `last` (the newest stamp seen) is a restart of time (a sim restarted), not an
    out-of-order message, when the node clock went back with it. Without use_sim_time the clock says
    nothing about the stamps' time base (sim stamps on a wall clock): a jump back counts as a restart."""
    if not node.get_parameter("use_sim_time").value:
        return True
    return node.get_clock().now().nanoseconds * 1e-9 < last


def stamp_ahead(stamp: float, now: float, limit: float) -> str | None:
    """Why a message stamped `stamp` is refused: more than `limit` s after the node clock `now` (it would
    become the newest stamp and make the good messages after it look old); None when it is not (now 0:
    no clock yet, nothing to judge by)."""
    if now > 0 and stamp > now + limit:
        return f"stamped {stamp:.3f} s, {stamp - now:.1f} s after the clock"
    return None


class RateStats:
    """Running timing figures (ms) for diagnostics: last, median and p95 of a recent window; with a
    `deadline` (s, the period the work must fit in), also how many of all samples missed it."""

    def __init__(self, window: int = 200, deadline: float | None = None):
        self._window, self._samples = window, deque()
        self.deadline = deadline
        self.count = self.missed = 0

    def add(self, seconds: float) -> None:
        self._samples.append(seconds * 1e3)
        if len(self._samples) > self._window:
            self._samples.popleft()
        self.count += 1
        if self.deadline is not None and seconds > self.deadline:
            self.missed += 1

    def summary(self, prefix: str) -> dict[str, float]:
        if not self._samples:
            return {}
        s = sorted(self._samples)
        out = {f"{prefix}_last_ms": self._samples[-1], f"{prefix}_p50_ms": s[len(s) // 2],
               f"{prefix}_p95_ms": s[min(len(s) - 1, int(0.95 * len(s)))]}
        if self.deadline is not None:
            out.update({f"{prefix}_deadline_ms": self.deadline * 1e3, f"{prefix}_missed": self.missed,
                        f"{prefix}_count": self.count})
        return out


class Stopwatch:
    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.t0


LOCKSTEP_DONE_TOPIC = "/lockstep/done"


def scan_end_time(stamp: float, times, now: float) -> float:
    """Sim time a scan stamped `stamp` (its start) with per-point offsets `times` was complete: what a
    node that finished it reports as done, so a lockstep sim never holds short of the next scan. The node
    clock `now` (sim time, the scan's publication at the latest) when the scan has no usable times."""
    if times is not None and len(times) and np.isfinite(stamp):
        finite = np.asarray(times, dtype=float)
        finite = finite[np.isfinite(finite)]
        if len(finite):
            return max(now, stamp + float(finite.max()))
    return now


class LockstepReporter:
    """Tells a lockstep sim that this node has finished its work up to a sim time: std_msgs/Header on
    /lockstep/done, frame_id = the node's name, stamp = that time. The sim holds time for the nodes in
    its `lockstep_followers`, so their latency in sim time stays bounded however slow the machine.
    Stamps are sim times: the node runs with use_sim_time, and reports the stamp of the input it finished
    (`done(t)`) or, for a timer-driven node, the tick its timer waits for next (`done_until_next`)."""

    def __init__(self, node: Node):
        self._pub = node.create_publisher(Header, LOCKSTEP_DONE_TOPIC, 10)
        self._node = node

    def done(self, t: float | None = None) -> None:
        """Report sim time t (default: the node's clock now) as done."""
        if t is None:
            t = self._node.get_clock().now().nanoseconds * 1e-9
        self._pub.publish(Header(frame_id=self._node.get_name(), stamp=sec_to_stamp(t)))

    def done_until_next(self, timer) -> None:
        """A periodic node has nothing to do before its timer's next tick: report that tick's time. The sim
        then holds at the next tick + lag, never before it, so a tick the timer skipped (rcl moves a late
        timer past missed periods) or a cycle that did not report cannot stall sim time below the tick
        that would report next (with lag >= the period); before, reporting the cycle's own time held the
        sim short of a skipped tick until lockstep_follower_timeout (4-5 wall s in most missions)."""
        now = self._node.get_clock().now().nanoseconds * 1e-9
        until = timer.time_until_next_call()
        self.done(now + max(0.0, until * 1e-9) if until is not None else now)


def make_executor(kind: str | None = None, context=None):
    """`events` (rclpy's EventsExecutor, the default: about 6x less CPU per message here than the
    SingleThreadedExecutor, measured with raw 500 Hz JointState; the doorway mission runs about a third
    faster in wall time) or `single`. AGILE_NAV_EXECUTOR, when set, overrides `kind` for every node.
    Nodes spin with spin_once in a loop (see run_node): this rclpy's EventsExecutor.spin() never fires
    timers, while spin_once serves wall and sim-time timers, messages and services."""
    kind = os.environ.get("AGILE_NAV_EXECUTOR") or kind or "events"
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind != "single":
        raise ValueError(f"executor {kind!r} is not 'events' or 'single'")
    return SingleThreadedExecutor(context=context)


class StopSignals:
    """SIGINT and SIGTERM only set `requested`; the spin loop checks it between callbacks and shuts down
    in order (executor, node, context). rclpy's own handlers instead shut the context down from another
    thread at once and raise KeyboardInterrupt wherever the main thread is, inside a callback too: a
    callback then running fails on the dead context and the executor logs its traceback ("Exception in
    'timers' callback: ... publisher's context is invalid"; 10 of 24 stops of a running sim, controller
    and planner). A second signal while stopping takes the signal's default action (a node stuck in
    shutdown still dies). `restore()` puts the previous handlers back. Use with
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.requested = threading.Event()
        self._previous = {s: signal.signal(s, self._on_signal) for s in self.SIGNALS}

    def _on_signal(self, signum, frame) -> None:
        if self.requested.is_set():
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
        self.requested.set()

    def restore(self) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)


def run_node(factory: Callable[..., Node], args: list[str] | None = None,
             executor: str | None = None) -> int:
    """main() body: init, spin, clean shutdown on SIGINT/SIGTERM (exit 0, see StopSignals); returns the
    exit code: 2 when a parameter is bad or unknown (ParameterError), 1 for another start-up error.
    With `--list-params` (before --ros-args): print the node's parameters and exit."""
    args = list(args if args is not None else sys.argv)
    if LIST_PARAMS in args:
        return list_parameters(factory, args)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopSignals()
    node = ex = None
    code = 0
    try:
        node = factory()
        check_overrides(node)
        ex = make_executor(executor)
        ex.add_node(node)
        # spin_once in a loop, not spin(): this rclpy's EventsExecutor.spin() never fires timers and
        # keeps a core busy, while spin_once serves timers (sim time too), messages and services
        while not stop.requested.is_set() and rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterError as e:
        print(f"[{e.node or _node_name(node, factory)}] {e}", file=sys.stderr)
        code = EXIT_BAD_PARAMETERS
    except Exception as e:
        # a start-up error: say it in one line, not a traceback wall
        print(f"[{_node_name(node, factory)}] fatal: {type(e).__name__}: {e}", file=sys.stderr)
        code = 1
    finally:
        if ex is not None:
            ex.shutdown()  # no callback runs past this point, so none meets a closed node
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                try:
                    close()
                except Exception as e:
                    print(f"[{node.get_name()}] error while closing: {e}", file=sys.stderr)
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        stop.restore()
    return code



# ---------------------------------------------------------------- link faults (test only)

def _topic_list_ok(v: str) -> bool:
    return all(t.strip().startswith("/") for t in v.split(",")) if v.strip() else True


@dataclass
class LinkFaultConfig:
    """Test only: a lossy, slow network link in front of some of a node's subscriptions, for a kernel
    without the netem qdisc (agile_nav.eval.two_hosts). Off unless `link_fault_topics` names some."""
    link_fault_topics: str = param(
        "", "test only: comma-separated absolute topic names whose incoming messages this node drops and "
            "delays as a lossy link would (empty: none)",
        check=(_topic_list_ok, "comma-separated absolute topic names"))
    link_fault_drop: float = param(0.0, "test only: fraction of those messages dropped, at random", ge=0.0, le=1.0)
    link_fault_delay: float = param(
        0.0, "test only: wall-clock seconds each kept message is held before the node's callback sees it "
             "(order kept, as on one link)", ge=0.0, le=10.0)


class LinkFaults:
    """The node's LinkFaultConfig (read at start-up) and the messages it holds back.
    Delays run on the steady clock: a link's latency is wall time, whatever sim time does. Held
    messages are released by a steady timer ticking every `TICK` s while any is held (this rclpy's
    EventsExecutor has no guard conditions to wake it from a thread). `dropped` and `delayed` count.
    The delay counts from when the executor takes the message, so a busy node adds its own wait."""

    TICK = 0.001

    def __init__(self, node: Node):
        cfg = declare_config(node, LinkFaultConfig)
        self.topics = {t.strip() for t in cfg.link_fault_topics.split(",") if t.strip()}
        self.drop, self.delay = cfg.link_fault_drop, cfg.link_fault_delay
        self._node = node
        self._rng = random.Random()
        self._held: deque = deque()  # (due, callback, message), in arrival order
        self._timer = None
        self._lock = threading.Lock()  # a multi-threaded executor may run both at once
        self.dropped = self.delayed = 0

    def wrap(self, topic: str, callback: Callable[[Any], None]) -> Callable[[Any], None]:
        """`callback` itself when `topic` (a resolved name) is not faulted."""
        if topic not in self.topics or (self.drop == 0.0 and self.delay == 0.0):
            return callback
        self._node.get_logger().warn(f"test-only link faults on {topic}: drop {self.drop:g}, "
                                     f"delay {self.delay * 1e3:g} ms")
        if self.delay > 0.0 and self._timer is None:  # made now: an executor may not see a timer made later
            self._timer = self._node.create_timer(
                self.TICK, self._release, clock=rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME))
            self._timer.cancel()

        def faulty(msg):
            if self.drop > 0.0 and self._rng.random() < self.drop:
                self.dropped += 1
            elif self.delay > 0.0:
                self.delayed += 1
                with self._lock:
                    self._held.append((time.monotonic() + self.delay, callback, msg))
                    if self._timer.is_canceled():
                        self._timer.reset()
            else:
                callback(msg)
        return faulty

    def _release(self) -> None:
        now, due = time.monotonic(), []
        with self._lock:
            while self._held and self._held[0][0] <= now:
                due.append(self._held.popleft())
            if not self._held:
                self._timer.cancel()  # no 1 kHz wake-ups while nothing is held
        for _, callback, msg in due:
            callback(msg)


def subscribe(node: Node, msg_type, topic: str, callback: Callable[[Any], None], qos, **kwargs):
    """`node.create_subscription(...)`, through the node's test-only link faults (declared on the first
    call: every node that subscribes this way has the `link_fault_*` parameters)."""
    faults = getattr(node, "_agile_link_faults", None)
    if faults is None:
        faults = node._agile_link_faults = LinkFaults(node)  # noqa: SLF001
    return node.create_subscription(msg_type, topic, faults.wrap(node.resolve_topic_name(topic), callback),
                                    qos, **kwargs)


# ---------------------------------------------------------------- TF
# /tf and /tf_static as tf2_msgs/TFMessage where tf2_msgs is importable: a real Jazzy install has it; with
# the PyPI wheels scripts/setup.sh builds it from its message definition (the same type hash as Jazzy's).
# Where neither worked, TfPublisher.available is false, the node says so once in its log and runs on.

try:
    from tf2_msgs.msg import TFMessage
    TF_IMPORT_ERROR = ""
except ImportError as e:  # PyPI wheels without the set-up's tf2_msgs build
    TFMessage = None
    TF_IMPORT_ERROR = str(e)

# What tf2_ros uses: /tf reliable volatile depth 100; /tf_static reliable transient-local depth 1
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
TF_STATIC_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)


def transform_msg(t: float, parent: str, child: str, xyz, quat_xyzw) -> TransformStamped:
    m = TransformStamped()
    m.header.stamp = sec_to_stamp(t)
    m.header.frame_id = parent
    m.child_frame_id = child
    tr, rot = m.transform.translation, m.transform.rotation
    tr.x, tr.y, tr.z = (float(v) for v in xyz)
    rot.x, rot.y, rot.z, rot.w = (float(v) for v in quat_xyzw)
    return m


def quat_wxyz_to_xyzw(q) -> np.ndarray:
    return np.array([q[1], q[2], q[3], q[0]], dtype=float)


class TfPublisher:
    """/tf (and, with `static`, a /tf_static latched publisher) for one node; no-ops without tf2_msgs."""

    def __init__(self, node: Node, enabled: bool = True, dynamic: bool = True, static: bool = False):
        self.available = enabled and TFMessage is not None
        self._node = node
        self._pub = self._static_pub = None
        self._static: dict[str, TransformStamped] = {}
        if not enabled:
            return
        if TFMessage is None:
            node.get_logger().warn(f"no TF: tf2_msgs is not importable ({TF_IMPORT_ERROR}); scripts/setup.sh "
                                   "builds it where the ROS 2 build wheels install (see docs/INTERFACES.md, TF)")
            return
        if dynamic:
            self._pub = node.create_publisher(TFMessage, "/tf", TF_QOS)
        if static:
            self._static_pub = node.create_publisher(TFMessage, "/tf_static", TF_STATIC_QOS)

    def send(self, transforms: Iterable[TransformStamped]) -> None:
        if self._pub is not None:
            self._pub.publish(TFMessage(transforms=list(transforms)))

    def send_static(self, transforms: Iterable[TransformStamped]) -> None:
        """Latched: every static transform this node has sent so far goes out again, as tf2_ros does."""
        if self._static_pub is None:
            return
        for m in transforms:
            self._static[m.child_frame_id] = m
        self._static_pub.publish(TFMessage(transforms=list(self._static.values())))
