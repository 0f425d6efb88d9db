"""A URDF of the robot generated from the one MJCF (a1.xml), for RViz's RobotModel and Foxglove.

Links carry the MJCF's visual geoms (box, sphere, cylinder; a capsule is drawn as a cylinder with its
length) and inertials; joints are the MJCF hinges as revolute joints with their ranges, torque and
velocity limits; a body without a joint (a foot) is a fixed joint; the lidar and IMU sites are fixed
links. The trunk is `base_link`. Link names are the TF frames that `link_tf` publishes.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from agile_nav.robot import model as robot
from agile_nav.robot.link_tf import _link_name


def _vec(text: str | None, default: str = "0 0 0") -> np.ndarray:
    return np.array([float(v) for v in (text or default).split()])


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def _geometry(geom: ET.Element) -> tuple[str, np.ndarray, np.ndarray] | None:
    """(URDF geometry XML, origin xyz, origin rpy) of an MJCF geom, None for a type URDF lacks."""
    kind = geom.get("type", "sphere")
    size = _vec(geom.get("size"), "0")
    pos, rpy = _vec(geom.get("pos")), _vec(geom.get("euler"))
    if geom.get("fromto"):
        a, b = np.split(_vec(geom.get("fromto")), 2)
        pos, axis = (a + b) / 2, b - a
        length = float(np.linalg.norm(axis))
        # a cylinder along z, tilted onto the fromto axis
        axis = axis / max(length, 1e-12)
        rpy = np.array([-np.arcsin(np.clip(axis[1], -1, 1)), np.arctan2(axis[0], axis[2]), 0.0])
        return f'<cylinder radius="{size[0]:.6g}" length="{length:.6g}"/>', pos, rpy
    if kind == "box":
        return f'<box size="{_fmt(2 * size)}"/>', pos, rpy
    if kind == "sphere":
        return f'<sphere radius="{size[0]:.6g}"/>', pos, rpy
    if kind in ("cylinder", "capsule"):
        return f'<cylinder radius="{size[0]:.6g}" length="{2 * size[1]:.6g}"/>', pos, rpy
    return None


def urdf_from_mjcf(mjcf: Path = robot.MJCF_PATH, name: str = "a1") -> str:
    """The URDF text of the robot in `mjcf`."""
    root = ET.parse(mjcf).getroot()
    trunk = next(b for b in root.iter("body") if b.get("name") == robot.BASE_BODY)
    lines = ['<?xml version="1.0"?>', f'<robot name="{name}">']

    def link(body: ET.Element) -> None:
        lname = _link_name(body.get("name"))
        lines.append(f'  <link name="{lname}">')
        inertial = body.find("inertial")
        if inertial is not None:
            ixx, iyy, izz = _vec(inertial.get("diaginertia"), "0 0 0")
            lines.extend([f'    <inertial><origin xyz="{_fmt(_vec(inertial.get("pos")))}"/>'
                      f'<mass value="{float(inertial.get("mass")):.6g}"/>'
                      f'<inertia ixx="{ixx:.6g}" iyy="{iyy:.6g}" izz="{izz:.6g}" ixy="0" ixz="0" iyz="0"/></inertial>'])
        for geom in body.findall("geom"):
            g = _geometry(geom)
            if g is not None:
                lines.append(f'    <visual><origin xyz="{_fmt(g[1])}" rpy="{_fmt(g[2])}"/>'
                             f'<geometry>{g[0]}</geometry></visual>')
        lines.append("  </link>")
        for site in body.findall("site") if body is trunk else ():
            if site.get("name") in (robot.LIDAR_SITE, robot.IMU_SITE):
                lines.extend([f'  <link name="{site.get("name")}"/>',
                          f'  <joint name="{site.get("name")}_mount" type="fixed"><parent link="{lname}"/>'
                          f'<child link="{site.get("name")}"/><origin xyz="{_fmt(_vec(site.get("pos")))}"/></joint>'])
        for child in body.findall("body"):
            joint = child.find("joint")
            cname = _link_name(child.get("name"))
            origin = f'<origin xyz="{_fmt(_vec(child.get("pos")))}"/>'
            if joint is None:
                lines.append(f'  <joint name="{cname}_fixed" type="fixed"><parent link="{lname}"/>'
                             f'<child link="{cname}"/>{origin}</joint>')
            else:
                lo, hi = _vec(joint.get("range"), "-3.14159 3.14159")
                lines.append(f'  <joint name="{joint.get("name")}" type="revolute"><parent link="{lname}"/>'
                             f'<child link="{cname}"/>{origin}<axis xyz="{_fmt(_vec(joint.get("axis"), "0 0 1"))}"/>'
                             f'<limit lower="{lo:.6g}" upper="{hi:.6g}" effort="{robot.TORQUE_LIMIT:g}" '
                             f'velocity="{robot.VELOCITY_LIMIT:g}"/></joint>')
            link(child)

    link(trunk)
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def main() -> None:  # python -m agile_nav.robot.urdf > a1.urdf
    print(urdf_from_mjcf(), end="")


if __name__ == "__main__":
    main()
