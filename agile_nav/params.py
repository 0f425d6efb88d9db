"""Config dataclasses <-> `config/*.yaml` (`<node>: ros__parameters:`), without ROS.

Every room keeps its settings in one dataclass whose fields carry their default and a description in
`field(metadata={"help": ...})`: that default is the one source of the parameter's value. A field that
holds another config dataclass becomes nested parameters with dotted names (`mpc.horizon`; in YAML
`mpc: {horizon: 10}`), as nav2 does. Nodes declare one ROS parameter per leaf (see
`agile_nav.nodes.common.declare_config`; `ros2 run agile_nav <node> --list-params` lists them);
`config/<node>.yaml` holds only what a deployment changes, and offline tools read it with `load_config`.

A field's metadata also states its range, next to its default (`param(0.4, "cell (m)", gt=0)`, or
`field(..., metadata={"help": ..., "gt": 0})`): bounds `gt`, `ge`, `lt`, `le` (of each element of a
list), `choices`, `len` (allowed lengths of a list), `min_len` and `check` (a predicate and what it asks
for); every float must be finite. A config
dataclass may add rules between its fields in a `validate(self)` method that raises ValueError.
`check(cfg)` applies them all; the nodes (`declare_config`, at start-up and for every run-time change)
and `from_dict` / `load_config` enforce them, so a range is stated once and enforced everywhere.
"""
from __future__ import annotations

import array
import copy
import dataclasses
import difflib
import math
import os
from pathlib import Path
from typing import Any, Iterable, Iterator, TypeVar

import yaml

T = TypeVar("T")


def package_root() -> Path:
    """Directory holding `config/`: the source tree, or `share/agile_nav` of an install."""
    here = Path(__file__).resolve().parent
    for cand in (here.parent, here.parent.parent):
        if (cand / "config").is_dir():
            return cand
    try:  # installed, not symlinked: look up the ament index
        prefix = _ament_prefix()
        if prefix:
            return Path(prefix) / "share" / "agile_nav"
    except Exception:
        pass
    return here.parent


def _ament_prefix() -> str | None:
    for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if p and (Path(p) / "share/ament_index/resource_index/packages/agile_nav").exists():
            return p
    return None


def config_path(name: str) -> Path:
    """Path of `config/<name>` (a `.yaml` suffix is added when missing)."""
    if not name.endswith(".yaml"):
        name += ".yaml"
    return package_root() / "config" / name


def read_ros_params(path: str | os.PathLike, node: str) -> dict[str, Any]:
    """The `ros__parameters` of `node` in a ROS 2 parameter file (also accepts `/**`)."""
    with open(path) as f:
        doc = yaml.safe_load(f) or {}
    for key in (node, "/" + node, "/**"):
        if key in doc and isinstance(doc[key], dict):
            return dict(doc[key].get("ros__parameters", {}) or {})
    return {}


def param(default: Any, help_text: str, **rules: Any):
    """A config dataclass field: its default (lists and nested configs copied per instance), its
    description and its range (`rules`: see RULES). `param(MpcSettings(), "...")` nests a settings
    dataclass (its fields become `name.field`)."""
    unknown = set(rules) - set(RULES)
    if unknown:  # a misspelt rule would silently check nothing
        raise TypeError(f"unknown parameter rule(s) {sorted(unknown)}; known: {sorted(RULES)}")
    meta = {"help": help_text, **rules}
    if isinstance(default, (list, tuple)):
        return dataclasses.field(default_factory=lambda: list(default), metadata=meta)
    if is_config(default):
        return dataclasses.field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


# ---------------------------------------------------------------- ranges

RULES = {  # metadata key -> how the rule reads in a message
    "gt": "> {}", "ge": ">= {}", "lt": "< {}", "le": "<= {}",
    "choices": "one of {}", "len": "{} values", "min_len": "at least {} long",
    "check": "{}",  # (predicate of a value, or of each element of a list; what it asks for)
}
_BOUNDS = {"gt": lambda v, b: v > b, "ge": lambda v, b: v >= b,
           "lt": lambda v, b: v < b, "le": lambda v, b: v <= b}


class ParameterError(ValueError):
    """Parameters out of their declared range, of the wrong type or unknown: `problems` holds one line
    per parameter; `where` the config dataclass, `node` the node's name (either may be empty)."""

    def __init__(self, problems: list[str], where: str = "", node: str = ""):
        self.problems, self.where, self.node = list(problems), where, node
        head = f"bad parameters for {where}" if where else "bad parameters"
        super().__init__(head + ":\n  " + "\n  ".join(self.problems))


def describe_range(meta: dict, is_list: bool = False) -> str:
    """What a field's rules allow, as a message says it ("> 0 and <= 1", "3 or 12 values, each >= 0");
    empty without rules."""
    parts, sizes = [], []
    for key, text in RULES.items():
        if key in meta:
            v = meta[key]
            if key == "choices":
                v = ", ".join(str(c) for c in v)
            elif key == "len":
                v = " or ".join(str(n) for n in (v if isinstance(v, (list, tuple)) else [v]))
            elif key == "min_len" and v == 1:
                text, v = "{}", "non-empty"
            elif key == "check":
                v = v[1]
            (sizes if key in ("len", "min_len") else parts).append(text.format(v))
    each = " and ".join(parts)
    if is_list and each:
        each = "each " + each
    return ", ".join(p for p in (" and ".join(sizes), each) if p)


def check_value(name: str, value: Any, meta: dict) -> str | None:
    """Why `value` breaks the rules in `meta` (a field's metadata), or None when it keeps them."""
    allowed = describe_range(meta, isinstance(value, (list, tuple)))
    out_of_range = f"parameter {name} = {value!r} is out of range: must be {allowed}"
    items = list(value) if isinstance(value, (list, tuple)) else [value]
    if isinstance(value, (list, tuple, str)):
        lengths = meta.get("len")
        if lengths is not None and len(value) not in (lengths if isinstance(lengths, (list, tuple)) else [lengths]):
            return out_of_range
        if len(value) < meta.get("min_len", 0):
            return out_of_range
    for v in items:
        if isinstance(v, float) and not math.isfinite(v):
            finite = "finite numbers" + (f", {allowed}" if allowed else "") if isinstance(value, (list, tuple)) \
                else "a finite number" + (f" {allowed}" if allowed else "")
            return f"parameter {name} = {value!r} is out of range: must be {finite}"
        if "choices" in meta and v not in meta["choices"]:
            return out_of_range
        if "check" in meta and not meta["check"][0](v):
            return out_of_range
        for key, ok in _BOUNDS.items():
            if key in meta and isinstance(v, (int, float)) and not isinstance(v, bool) and not ok(v, meta[key]):
                return out_of_range
    return None


def check(cfg: Any, prefix: str = "") -> list[str]:
    """Every broken rule of a config dataclass instance: each leaf against its field's range, then each
    (nested) config's own `validate()` where its fields are in range. Names carry `prefix`."""
    problems = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if is_config(value):
            problems += check(value, f"{prefix}{f.name}.")
        else:
            problem = check_value(prefix + f.name, value, f.metadata)
            if problem:
                problems.append(problem)
    validate = getattr(cfg, "validate", None)
    if not problems and callable(validate):
        try:
            validate()
        except ValueError as e:
            problems.append(f"{prefix.rstrip('.') or type(cfg).__name__}: {e}")
    return problems


def check_config(cfg: Any, prefix: str = "") -> None:
    """Raise ParameterError naming every broken rule of `cfg` (see `check`)."""
    problems = check(cfg, prefix)
    if problems:
        raise ParameterError(problems, type(cfg).__name__)


def is_config(obj: Any) -> bool:
    """A config dataclass instance (a field holding one becomes nested parameters)."""
    return dataclasses.is_dataclass(obj) and not isinstance(obj, type)


def leaves(cfg: Any, prefix: str = "") -> Iterator[tuple[str, Any, str]]:
    """(dotted name, value, description) of every parameter of a config dataclass (a class: its defaults).

    A field whose value is itself a config dataclass contributes its fields as `field.sub` (nav2's
    nested parameters: `mpc.horizon`, YAML `mpc: {horizon: 10}`), recursively."""
    for name, value, meta in leaf_fields(cfg, prefix):
        yield name, value, meta.get("help", "")


def leaf_fields(cfg: Any, prefix: str = "") -> Iterator[tuple[str, Any, dict]]:
    """(dotted name, value, field metadata: help text and range) of every parameter, as `leaves`."""
    obj = cfg() if isinstance(cfg, type) else cfg
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if is_config(value):
            yield from leaf_fields(value, f"{prefix}{f.name}.")
        else:
            yield prefix + f.name, value, f.metadata


def flatten(values: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts (as YAML holds nested parameters) -> dotted keys; dotted keys pass through."""
    out: dict[str, Any] = {}
    for k, v in values.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + str(k)] = v
    return out


def replace_leaves(cfg: T, changes: dict[str, Any]) -> T:
    """A copy of `cfg` with dotted-name leaves replaced (values taken as given)."""
    own: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for name, v in changes.items():
        head, dot, rest = name.partition(".")
        if dot:
            nested.setdefault(head, {})[rest] = v
        else:
            own[head] = v
    for head, sub in nested.items():
        own[head] = replace_leaves(getattr(cfg, head), sub)
    return dataclasses.replace(cfg, **own)


def from_dict(cls: type[T], values: dict[str, Any], strict: bool = True) -> T:
    """Build a config dataclass from a dict (flat, dotted or nested keys), coercing ints/floats/lists to
    the field types and checking the ranges (ParameterError, a ValueError). strict: a key that is no
    parameter of `cls` is an error, else it is ignored."""
    defaults = {name: value for name, value, _ in leaves(cls)}
    flat = flatten(values)
    unknown = set(flat) - set(defaults)
    if strict and unknown:
        raise ValueError(f"unknown parameter(s) for {cls.__name__}: "
                         + ", ".join(f"{k}{closest_hint(k, defaults)}" for k in sorted(unknown)))
    cfg = replace_leaves(cls(), {k: coerce_value(k, v, defaults[k]) for k, v in flat.items() if k in defaults})
    check_config(cfg)
    return cfg


def closest_hint(name: str, known: Iterable[str]) -> str:
    """' (did you mean X?)' with the known name closest to a misspelt one, or '' when none is close."""
    match = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f" (did you mean {match[0]}?)" if match else ""


def coerce_value(name: str, v: Any, default: Any) -> Any:
    if isinstance(default, bool):
        if not isinstance(v, bool):
            raise ValueError(f"parameter {name}: expected a bool, got {v!r}")
        return v
    if isinstance(default, float):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"parameter {name}: expected a number, got {v!r}")
        return float(v)
    if isinstance(default, int):
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"parameter {name}: expected an integer, got {v!r}")
        return int(v)
    if isinstance(default, (list, tuple)):
        if isinstance(v, array.array):  # how rclpy hands over a numeric array set through its services
            v = v.tolist()
        if not isinstance(v, (list, tuple)):
            raise ValueError(f"parameter {name}: expected a list, got {v!r}")
        if default and isinstance(default[0], float):
            return [float(x) for x in v]
        return list(v)
    if isinstance(default, str):
        if not isinstance(v, str):
            raise ValueError(f"parameter {name}: expected a string, got {v!r}")
        return v
    return v


def load_config(cls: type[T], file: str | os.PathLike, node: str, overrides: dict[str, Any] | None = None) -> T:
    """Config dataclass from the `node` section of a parameter file, then `overrides` (dotted or nested
    keys). Keys of the section that are not fields of `cls` are ignored, since one node's section may
    configure several dataclasses (the node's own and its room's)."""
    values = flatten(read_ros_params(file, node))
    values.update(flatten(overrides or {}))
    return from_dict(cls, values, strict=False)
