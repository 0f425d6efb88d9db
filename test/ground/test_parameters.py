"""One source of truth per parameter. For every node: each key of its config/<node>.yaml is a parameter the
node declares and says something the defaults do not (a value equal to the default is stated twice); the
same parameter name in two config dataclasses carries one default, apart from the listed exceptions; the
robot's mounts and limits come from agile_nav/robot/model.py. Also: nested parameters (`mpc.horizon`)
from YAML dicts and `-p`, run-time changes validated, --list-params; every numeric parameter of every node
declares its range, and a bad value is refused naming the parameter and its range."""
from __future__ import annotations

import dataclasses
import importlib
from pathlib import Path

import pytest
import yaml
from rclpy.parameter import Parameter

from agile_nav.nodes.common import declared_configs, declared_parameters
from agile_nav.params import ParameterError, config_path, flatten, leaves, read_ros_params

NODES = {  # node name -> (module, class); config/<name>.yaml is its parameter file
    "sim": ("agile_nav.nodes.sim_node", "SimNode"),
    "controller": ("agile_nav.nodes.controller_node", "ControllerNode"),
    "odometry": ("agile_nav.nodes.odometry_node", "OdometryNode"),
    "mapping": ("agile_nav.nodes.mapping_node", "MappingNode"),
    "planner": ("agile_nav.nodes.planner_node", "PlannerNode"),
    "recorder": ("agile_nav.nodes.recorder_node", "Recorder"),
}

# Same name, two defaults, on purpose: (name, the dataclasses) -> why.
DIFFERENT_DEFAULTS = {
    ("damping_kd", frozenset({"SimConfig", "ControllerConfig"})):
        "the sim's motor drivers damp without commands (2.0); the controller's own damping after a fall (1.0)",
    ("fall_height", frozenset({"SimConfig", "ControllerConfig"})):
        "the sim judges the mission (fallen: 0.15 m); the controller's own detector switches to damping (0.14 m)",
    ("fall_tilt", frozenset({"SimConfig", "ControllerConfig"})):
        "the sim judges the mission (1.0 rad); the controller's own detector switches to damping (0.9 rad)",
    ("fz_max", frozenset({"MpcSettings", "WbcSettings"})):
        "the MPC plans normal forces up to 150 N; the WBC, tracking them plus its swing and base tasks, may use 200 N",
    ("eps_abs", frozenset({"MpcSettings", "WbcSettings"})):
        "tolerances of two different QPs: the MPC's in scaled forces (1e-3), the WBC's in accelerations and N (1e-5)",
    ("horizon", frozenset({"MpcSettings", "NmpcSettings"})):
        "two MPCs: the convex one plans 10 steps (0.4 s), the nonlinear one 13 (0.52 s: its issue asks >= 0.5 s)",
    ("eps_abs", frozenset({"MpcSettings", "NmpcSettings"})):
        "two MPCs' QPs: at the convex one's 1e-3 the nonlinear one's iterates cycled where h_s binds (1e-6)",
    ("eps_abs", frozenset({"WbcSettings", "NmpcSettings"})):
        "tolerances of two different QPs: the nonlinear MPC's in scaled forces (1e-6), the WBC's (1e-5)",
}


def make(name: str, ctx, tmp_path: Path, params_file: Path | None = None, overrides=()):
    module, cls = NODES[name]
    node_cls = getattr(importlib.import_module(module), cls)
    overrides = list(overrides)
    if name == "recorder":  # a bag in the test's directory, not the working directory
        overrides.append(Parameter("output", value=str(tmp_path / f"bag_{len(list(tmp_path.iterdir()))}")))
    cli = ["--ros-args", "--params-file", str(params_file)] if params_file else None
    return node_cls(context=ctx, cli_args=cli, parameter_overrides=overrides)


def rclpy_defaults(ctx) -> dict:
    """Parameters every rclpy node declares by itself, with their defaults (use_sim_time: False, ...)."""
    import rclpy
    n = rclpy.create_node("bare", context=ctx)
    try:
        return {k: p.value for k, p in n._parameters.items()}  # noqa: SLF001
    finally:
        n.destroy_node()


def yaml_problems(node, params_file: Path, node_name: str, base: dict) -> list[str]:
    """What is wrong with the node's section of a parameter file: keys the node does not declare, values
    equal to the default (stated twice), values the node did not take (it was built with this file)."""
    defaults = {**base, **{k: d for k, (d, _) in declared_parameters(node).items()}}
    problems = []
    for key, value in flatten(read_ros_params(params_file, node_name)).items():
        if not node.has_parameter(key):
            problems.append(f"{key}: not a parameter of the {node_name} node")
        elif _same(value, defaults.get(key)):
            problems.append(f"{key}: {value!r} is the default already (stated twice)")
    return problems


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return float(a) == float(b)
    return a == b


@pytest.mark.parametrize("name", list(NODES))
def test_yaml_keys_are_declared_parameters_and_no_default_is_stated_twice(name, ros_context, tmp_path):
    path = config_path(name)
    assert path.is_file(), f"config/{name}.yaml is missing"
    node = make(name, ros_context, tmp_path, params_file=path)
    try:
        base = rclpy_defaults(ros_context)
        assert yaml_problems(node, path, name, base) == []
        for key, value in flatten(read_ros_params(path, name)).items():  # the node took every value
            assert _same(node.get_parameter(key).value, value), key
        # the check can fail: a renamed (old flat) key, a misspelt one and a restated default
        bad = tmp_path / f"{name}_bad.yaml"
        doc = yaml.safe_load(path.read_text()) or {}
        section = doc.setdefault(name, {}).setdefault("ros__parameters", {}) or {}
        doc[name]["ros__parameters"] = section
        key, (default, _) = next(iter(declared_parameters(node).items()))
        section.update({"no_such_parameter": 1, key: default})
        bad.write_text(yaml.safe_dump(doc))
        problems = yaml_problems(node, bad, name, base)
        assert any(p.startswith("no_such_parameter: not a parameter") for p in problems), problems
        assert any(p.startswith(f"{key}: ") and "stated twice" in p for p in problems), problems
    finally:
        close = getattr(node, "close", None)
        if callable(close):
            close()
        node.destroy_node()


def node_config_classes(ctx, tmp_path) -> dict[str, list[type]]:
    """node -> the config dataclasses it declares (as the nodes do at start-up)."""
    out = {}
    for name in NODES:
        node = make(name, ctx, tmp_path)
        try:
            out[name] = [cls for _, cls in declared_configs(node)]
        finally:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
    return out


def same_name_conflicts(classes: list[type]) -> dict[tuple[str, frozenset], dict[str, object]]:
    """Leaf parameter name -> {dataclass: default} where two dataclasses give one name two defaults."""
    by_name: dict[str, dict[str, object]] = {}
    seen = set()

    def walk(cls):
        if cls in seen:
            return
        seen.add(cls)
        obj = cls()
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v):
                walk(type(v))
            else:
                by_name.setdefault(f.name, {})[cls.__name__] = v

    for cls in classes:
        walk(cls)
    out = {}
    for name, owners in by_name.items():
        values = list(owners.items())
        for i, (a, va) in enumerate(values):
            for b, vb in values[i + 1:]:
                if not _same(va, vb):
                    out[(name, frozenset({a, b}))] = {a: va, b: vb}
    return out


def test_one_name_one_default_across_the_config_dataclasses(ros_context, tmp_path):
    classes = [c for cs in node_config_classes(ros_context, tmp_path).values() for c in cs]
    assert {"ControllerConfig", "SimConfig", "OdometryConfig", "MappingConfig"} <= {c.__name__ for c in classes}
    conflicts = same_name_conflicts(classes)
    unexplained = {k: v for k, v in conflicts.items() if k not in DIFFERENT_DEFAULTS}
    assert not unexplained, f"one name, two defaults (unify them or explain them in DIFFERENT_DEFAULTS): {unexplained}"
    stale = set(DIFFERENT_DEFAULTS) - set(conflicts)
    assert not stale, f"DIFFERENT_DEFAULTS lists what no longer differs: {stale}"

    # the scan can fail: two dataclasses that disagree on `speed`
    @dataclasses.dataclass
    class A:
        speed: float = 1.0

    @dataclasses.dataclass
    class B:
        speed: float = 2.0
    assert ("speed", frozenset({"A", "B"})) in same_name_conflicts([A, B])


def test_mounts_and_limits_come_from_the_robot_description():
    from agile_nav.control.controller import ControllerConfig
    from agile_nav.nodes.odometry_node import OdometryNodeConfig
    from agile_nav.perception.occupancy import MappingConfig
    from agile_nav.perception.odometry import OdometryConfig
    from agile_nav.robot import model as robot
    from agile_nav.sim.simulator import SimConfig

    m = robot.load_mujoco()
    site = m.site(robot.LIDAR_SITE)
    assert list(robot.LIDAR_EXTRINSIC[:3]) == pytest.approx(site.pos) and list(site.quat) == [1, 0, 0, 0]
    assert m.body(site.bodyid[0]).name == robot.BASE_BODY
    assert OdometryConfig().lidar_extrinsic == MappingConfig().lidar_extrinsic == list(robot.LIDAR_EXTRINSIC)
    imu = m.site(robot.IMU_SITE)
    assert list(robot.IMU_OFFSET) == pytest.approx(imu.pos) and list(imu.quat) == [1, 0, 0, 0]
    assert OdometryNodeConfig().imu_rotation == list(robot.IMU_ROTATION)
    assert SimConfig().torque_limit == ControllerConfig().torque_limit == robot.TORQUE_LIMIT
    with pytest.raises(ValueError, match="no site"):
        robot.site_pose("no_such_site")


def test_controller_settings_are_nested_parameters(ros_context, tmp_path):
    from agile_nav.nodes.common import parameter_table, unknown_overrides
    from agile_nav.nodes.controller_node import ControllerNode

    path = tmp_path / "controller.yaml"
    section = {"mpc": {"horizon": 12, "dt": 0.05}, "safety": {"threshold": "high"}, "mpc_horizon": 7}
    path.write_text(yaml.safe_dump({"controller": {"ros__parameters": section}}))
    cli = ["--ros-args", "--params-file", str(path), "-p", "mpc.dt:=0.045", "-p", "reference.v_max_x:=1"]
    with pytest.raises(ParameterError, match="safety.threshold: expected a number, got 'high'"):
        ControllerNode(context=ros_context, cli_args=cli)  # a bad value stops the node
    del section["safety"]
    path.write_text(yaml.safe_dump({"controller": {"ros__parameters": section}}))
    node = ControllerNode(context=ros_context, cli_args=cli)
    try:
        cfg = node.cfg
        assert cfg.mpc.horizon == 12 and cfg.mpc.dt == 0.045           # YAML dict, then -p (the later wins)
        assert cfg.reference.v_max_x == 1.0 and isinstance(cfg.reference.v_max_x, float)
        assert node.controller.mpc.s.horizon == 12 and node.controller.mpc.safety is cfg.safety
        assert node.controller.reference.safety is cfg.safety           # one safety setting, two users
        assert node.controller.mpc_stand.s.horizon == cfg.mpc.horizon_stand
        assert unknown_overrides(node) == ["mpc_horizon"]              # the old flat name is not taken silently
        res = node.set_parameters([Parameter("mpc.horizon", value="x")])[0]
        assert not res.successful and "expected an integer" in res.reason
        res = node.set_parameters([Parameter("mpc.horizon", value=8)])[0]
        assert not res.successful and "start-up only" in res.reason
        res = node.set_parameters([Parameter("mpc.horizon", value=0)])[0]  # out of range: says so first
        assert not res.successful and res.reason == "parameter mpc.horizon = 0 is out of range: must be >= 1"
        table = parameter_table(node)
        assert "mpc.horizon = 10  (here: 12)  [>= 1]" in table and "safety.threshold = 3.0  [> 0]" in table
        assert "h_s threshold h_th" in table
    finally:
        node.destroy_node()


def test_from_dict_takes_nested_and_dotted_keys():
    from agile_nav.control.controller import ControllerConfig
    from agile_nav.params import from_dict, replace_leaves

    cfg = from_dict(ControllerConfig, {"mpc": {"horizon": 12}, "safety.enabled": False, "mu": 1})
    assert cfg.mpc.horizon == 12 and not cfg.safety.enabled and cfg.mu == 1.0
    assert ControllerConfig().mpc.horizon == 10  # defaults untouched
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) for ControllerConfig: mpc_horizon \(did you mean mpc.horizon\?\)"):
        from_dict(ControllerConfig, {"mpc_horizon": 12})
    with pytest.raises(ParameterError, match="mpc.horizon = 0 is out of range: must be >= 1"):
        from_dict(ControllerConfig, {"mpc": {"horizon": 0}})  # offline tools get the ranges too
    with pytest.raises(ValueError, match="expected a bool"):
        from_dict(ControllerConfig, {"safety": {"enabled": "yes"}})
    assert replace_leaves(cfg, {"mpc.dt": 0.05}).mpc.dt == 0.05 and cfg.mpc.dt == 0.04
    names = [n for n, _, _ in leaves(ControllerConfig)]
    assert "mpc.horizon" in names and "safety.threshold" in names and "mpc" not in names


# Numeric parameters with no declared range, on purpose: any finite value means something -> what.
ANY_FINITE = {
    ("SimNodeConfig", "real_time_factor"): "<= 0 runs flat out",
    ("SimNodeConfig", "ground_truth_tf_rate"): "<= 0 publishes none",
    ("SimConfig", "command_timeout"): "<= 0 never times out",
    ("EstimatorSettings", "ground_height"): "a height in the world",
    ("EstimatorSettings", "gyro_bias_time_constant"): "<= 0: no bias estimate",
    ("MappingConfig", "z_min"): "a height relative to the trunk (MappingConfig.validate orders z_min < z_max)",
    ("MappingConfig", "z_max"): "a height relative to the trunk",
}


def unranged_numbers(classes) -> set[tuple[str, str]]:
    """(dataclass, field) of every number or list parameter, nested ones too, whose metadata states no
    range rule."""
    from agile_nav.params import RULES, is_config
    out = set()

    def walk(obj):
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if is_config(v):
                walk(v)
            elif isinstance(v, (int, float, list)) and not isinstance(v, bool) and not set(f.metadata) & set(RULES):
                out.add((type(obj).__name__, f.name))
    for cls in classes:
        walk(cls())
    return out


def test_every_numeric_parameter_of_every_node_declares_its_range(ros_context, tmp_path):
    classes = [c for cs in node_config_classes(ros_context, tmp_path).values() for c in cs]
    missing = unranged_numbers(classes) - set(ANY_FINITE)
    assert not missing, f"numeric parameters without a range (add gt/ge/lt/le/len to the field, or list them in ANY_FINITE): {sorted(missing)}"
    assert not set(ANY_FINITE) - unranged_numbers(classes), "ANY_FINITE lists what has a range now"

    @dataclasses.dataclass  # the scan can fail
    class A:
        rate: float = dataclasses.field(default=1.0, metadata={"help": "Hz"})
    assert unranged_numbers([A]) == {("A", "rate")}


def test_ranges_name_the_parameter_and_what_it_allows():
    from agile_nav.params import check, check_config, param
    from agile_nav.sim.simulator import SimConfig

    @dataclasses.dataclass
    class Inner:
        gain: float = param(1.0, "a gain", ge=0, le=1)

    @dataclasses.dataclass
    class Cfg:
        rate: float = param(10.0, "Hz", gt=0)
        mode: str = param("a", "mode", choices=("a", "b"))
        pose: list = param([0.0, 0.0, 0.0], "[x, y, yaw]", len=(3, 6))
        name: str = param("x", "a name", min_len=1)
        entries: list = param(["n:1"], "node:lag", check=(lambda e: ":" in e, "'node:lag'"))
        inner: Inner = param(Inner(), "nested")

        def validate(self):
            if self.rate > 100:
                raise ValueError("rate must not exceed 100 with this mode")

    assert check(Cfg()) == []
    bad = Cfg(rate=-10.0, mode="c", pose=[1.0, 2.0], name="", entries=["n:1", "typo"], inner=Inner(gain=2.0))
    assert check(bad, "p_") == [
        "parameter p_rate = -10.0 is out of range: must be > 0",
        "parameter p_mode = 'c' is out of range: must be one of a, b",
        "parameter p_pose = [1.0, 2.0] is out of range: must be 3 or 6 values",
        "parameter p_name = '' is out of range: must be non-empty",
        "parameter p_entries = ['n:1', 'typo'] is out of range: must be each 'node:lag'",
        "parameter p_inner.gain = 2.0 is out of range: must be >= 0 and <= 1"]
    assert check(Cfg(rate=float("nan"))) == ["parameter rate = nan is out of range: must be a finite number > 0"]
    assert check(Cfg(pose=[0.0, float("inf"), 0.0])) == [
        "parameter pose = [0.0, inf, 0.0] is out of range: must be finite numbers, 3 or 6 values"]
    assert check(Cfg(rate=200.0)) == ["Cfg: rate must not exceed 100 with this mode"]  # rules between fields
    with pytest.raises(ParameterError, match="physics_dt"):
        check_config(SimConfig(control_dt=0.0015))  # not a whole number of physics steps
    with pytest.raises(TypeError, match="unknown parameter rule"):
        param(1.0, "typo'd rule", gte=0)
