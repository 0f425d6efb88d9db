"""Config dataclasses <-> `config/*.yaml` (`<node>: ros__parameters:`), without ROS.

Every room keeps its settings in one dataclass whose fields carry a description in
`field(metadata={"help": ...})`. Nodes declare one ROS parameter per field (see
`agile_nav.nodes.common.declare_config`); offline tools read the same YAML with `load_config`.
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, TypeVar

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


def from_dict(cls: type[T], values: dict[str, Any], strict: bool = True) -> T:
    """Build a config dataclass from a flat dict, coercing ints/floats/lists to the field types."""
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(values) - set(names)
    if strict and unknown:
        raise ValueError(f"unknown parameter(s) for {cls.__name__}: {sorted(unknown)}")
    kwargs = {}
    for k, v in values.items():
        if k not in names:
            continue
        default = getattr(cls(), k)
        kwargs[k] = coerce_value(k, v, default)
    return cls(**kwargs)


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


def load_config(cls: type[T], file: str | os.PathLike, node: str, strict: bool = False) -> T:
    """Config dataclass from the `node` section of a parameter file (unknown keys ignored by default,
    since one node's section may configure several rooms)."""
    return from_dict(cls, read_ros_params(file, node), strict=strict)


def describe(cls: type) -> dict[str, str]:
    """Field name -> description, from `metadata['help']`."""
    return {f.name: f.metadata.get("help", "") for f in dataclasses.fields(cls)}
