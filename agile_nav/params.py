"""Config dataclasses <-> `config/*.yaml` (`<node>: ros__parameters:`), without ROS.

Every room keeps its settings in one dataclass whose fields carry their default and a description in
`field(metadata={"help": ...})`: that default is the one source of the parameter's value. A field that
holds another config dataclass becomes nested parameters with dotted names (`mpc.horizon`; in YAML
`mpc: {horizon: 10}`), as nav2 does. Nodes declare one ROS parameter per leaf (see
`agile_nav.nodes.common.declare_config`; `ros2 run agile_nav <node> --list-params` lists them);
`config/<node>.yaml` holds only what a deployment changes, and offline tools read it with `load_config`.
"""
from __future__ import annotations

import copy
import dataclasses
import os
from pathlib import Path
from typing import Any, Iterator, TypeVar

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


def param(default: Any, help_text: str):
    """A config dataclass field: its default (lists and nested configs copied per instance) and its
    description. `param(MpcSettings(), "...")` nests a settings dataclass (its fields become `name.field`)."""
    if isinstance(default, (list, tuple)):
        return dataclasses.field(default_factory=lambda: list(default), metadata={"help": help_text})
    if is_config(default):
        return dataclasses.field(default_factory=lambda: copy.deepcopy(default), metadata={"help": help_text})
    return dataclasses.field(default=default, metadata={"help": help_text})


def is_config(obj: Any) -> bool:
    """A config dataclass instance (a field holding one becomes nested parameters)."""
    return dataclasses.is_dataclass(obj) and not isinstance(obj, type)


def leaves(cfg: Any, prefix: str = "") -> Iterator[tuple[str, Any, str]]:
    """(dotted name, value, description) of every parameter of a config dataclass (a class: its defaults).

    A field whose value is itself a config dataclass contributes its fields as `field.sub` (nav2's
    nested parameters: `mpc.horizon`, YAML `mpc: {horizon: 10}`), recursively."""
    obj = cfg() if isinstance(cfg, type) else cfg
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if is_config(value):
            yield from leaves(value, f"{prefix}{f.name}.")
        else:
            yield prefix + f.name, value, f.metadata.get("help", "")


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
    the field types. strict: a key that is no parameter of `cls` is an error, else it is ignored."""
    defaults = {name: value for name, value, _ in leaves(cls)}
    flat = flatten(values)
    unknown = set(flat) - set(defaults)
    if strict and unknown:
        raise ValueError(f"unknown parameter(s) for {cls.__name__}: {sorted(unknown)}")
    return replace_leaves(cls(), {k: coerce_value(k, v, defaults[k]) for k, v in flat.items() if k in defaults})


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
