"""URDF built from a hand profile.

The simulated hand and ``handctl profile urdf`` share this one builder. Each finger is a
serial chain of revolute joints, each followed by a box phalanx that extends along the joint
frame's +x, with the flexion axis +z and the palmar (gripping) face on +y. Inertias are
written explicitly so the simulator uses them: box inertia about the centre of mass, plus the
link's ``armature_kgm2`` on its joint axis (the reflected inertia of servo, tendon and pulley
that a bare 3D-printed phalanx would not have; it is also what keeps the stiff tendon spring
numerically stable at the physics rate).

With ``export=True`` coupled joints carry ``<mimic>`` tags so kinematic URDF tools (RViz,
robot_state_publisher, urdfpy) can move the hand from one value per motor: a tendon finger's
distal joints follow its first joint in proportion to their ranges (the free-closing shape),
and a direct drive's extra joints follow its first joint by the ratio of their gearings.
PyBullet ignores ``<mimic>``; the simulator drives the tendon itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from handctl.errors import ProfileError
from handctl.profile import Finger, HandProfile, Link

_COLOURS = {
    "palm": "0.82 0.80 0.76 1",
    "finger": "0.93 0.91 0.86 1",
    "thumb": "0.88 0.84 0.78 1",
}


def _rpy_to_matrix(rpy: Sequence[float]) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _matrix_to_rpy(m: np.ndarray) -> tuple[float, float, float]:
    pitch = math.asin(max(-1.0, min(1.0, -m[2, 0])))
    if abs(m[2, 0]) < 1 - 1e-9:
        roll = math.atan2(m[2, 1], m[2, 2])
        yaw = math.atan2(m[1, 0], m[0, 0])
    else:  # gimbal lock: put everything in yaw
        roll = 0.0
        yaw = math.atan2(-m[0, 1], m[1, 1])
    return roll, pitch, yaw


def link_name(joint: str) -> str:
    """Name of the phalanx link that follows ``joint``."""
    return f"{joint}_link"


def _box_inertia(mass: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return (
        mass * (sy**2 + sz**2) / 12.0,
        mass * (sx**2 + sz**2) / 12.0,
        mass * (sx**2 + sy**2) / 12.0,
    )


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _link_xml(name: str, link: Link, colour: str) -> str:
    length, thick, width = link.length_mm / 1000, link.thickness_mm / 1000, link.width_mm / 1000
    mass = link.mass_g / 1000
    ixx, iyy, izz = _box_inertia(mass, length, thick, width)
    # Armature is added on every principal axis, not only the joint's: Bullet rejects (and
    # zeroes) a tensor that breaks the triangle inequality, and the other axes are locked
    # by the joint anyway.
    ixx, iyy, izz = (v + link.armature_kgm2 for v in (ixx, iyy, izz))
    box = f'<box size="{_fmt(length, thick, width)}"/>'
    origin = f'<origin xyz="{_fmt(length / 2, 0, 0)}" rpy="0 0 0"/>'
    return f"""  <link name={quoteattr(name)}>
    <inertial>{origin}<mass value="{mass:.6g}"/>
      <inertia ixx="{ixx:.6g}" iyy="{iyy:.6g}" izz="{izz:.6g}" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual>{origin}<geometry>{box}</geometry><material name="{colour}"/></visual>
    <collision>{origin}<geometry>{box}</geometry></collision>
  </link>
"""


def _mimics(profile: HandProfile) -> dict[str, tuple[str, float]]:
    """joint -> (leader joint, multiplier) for every joint that follows another."""
    ranges = {lk.joint: lk.upper_deg - lk.lower_deg for f in profile.fingers for lk in f.links}
    out: dict[str, tuple[str, float]] = {}
    for motor in profile.motors:
        if motor.tendon is not None:
            lead, *rest = motor.tendon.joints
            for j in rest:
                out[j] = (lead, ranges.get(j, 1.0) / ranges.get(lead, 1.0))
        elif motor.direct is not None and len(motor.direct.joints) > 1:
            lead, *rest = motor.direct.joints
            r0 = motor.direct.ratios[0] or 1.0
            for j, r in zip(rest, motor.direct.ratios[1:], strict=True):
                out[j] = (lead, r / r0)
    return out


def _finger_xml(finger: Finger, mimics: dict[str, tuple[str, float]], export: bool) -> str:
    parts: list[str] = []
    parent = "palm"
    colour = "thumb" if finger.name.upper().startswith("T") else "finger"
    for i, link in enumerate(finger.links):
        if i == 0:
            xyz = tuple(v / 1000 for v in finger.base_mm)
            rot = _rpy_to_matrix(tuple(math.radians(v) for v in finger.base_rpy_deg))
            rot = rot @ _rpy_to_matrix(tuple(math.radians(v) for v in link.rpy_deg))
            rpy: tuple[float, ...] = _matrix_to_rpy(rot)
        else:
            xyz = (finger.links[i - 1].length_mm / 1000, 0.0, 0.0)
            rpy = tuple(math.radians(v) for v in link.rpy_deg)
        child = link_name(link.joint)
        parts.append(_link_xml(child, link, colour))
        mimic = ""
        if export and link.joint in mimics:
            lead, mult = mimics[link.joint]
            mimic = f'\n    <mimic joint={quoteattr(lead)} multiplier="{mult:.6g}" offset="0"/>'
        parts.append(
            f"""  <joint name={quoteattr(link.joint)} type="revolute">
    <parent link={quoteattr(parent)}/><child link={quoteattr(child)}/>
    <origin xyz="{_fmt(*xyz)}" rpy="{_fmt(*rpy)}"/>
    <axis xyz="{_fmt(*link.axis)}"/>
    <limit lower="{math.radians(link.lower_deg):.6g}" upper="{math.radians(link.upper_deg):.6g}"
           effort="5" velocity="20"/>
    <dynamics damping="{link.damping_nms_per_rad:.6g}" friction="{link.friction_nm:.6g}"/>{mimic}
  </joint>
"""
        )
        parent = child
    return "".join(parts)


def urdf_path(profile: HandProfile) -> Path:
    """The external URDF a profile names, resolved against the profile file's folder."""
    assert profile.urdf is not None
    path = Path(profile.urdf.path)
    if not path.is_absolute() and profile.source_path is not None:
        path = profile.source_path.parent / path
    return path


def build_urdf(profile: HandProfile, *, export: bool = True) -> str:
    """URDF text for ``profile`` (lengths in metres, angles in radians, as URDF wants).

    For a profile that names an external URDF, that file's text is returned unchanged.
    """
    if profile.urdf is not None:
        path = urdf_path(profile)
        try:
            return path.read_text()
        except OSError as exc:
            raise ProfileError(f"urdf.path {profile.urdf.path!r}: cannot read: {exc}") from None
    palm = profile.palm
    sx, sy, sz = (v / 1000 for v in palm.size_mm)
    cx, cy, cz = (v / 1000 for v in palm.center_mm)
    pm = palm.mass_g / 1000
    ixx, iyy, izz = _box_inertia(pm, sx, sy, sz)
    materials = "".join(
        f'  <material name="{name}"><color rgba="{rgba}"/></material>\n'
        for name, rgba in _COLOURS.items()
    )
    origin = f'<origin xyz="{_fmt(cx, cy, cz)}" rpy="0 0 0"/>'
    box = f'<box size="{_fmt(sx, sy, sz)}"/>'
    mimics = _mimics(profile)
    fingers = "".join(_finger_xml(f, mimics, export) for f in profile.fingers)
    # XML forbids "--" inside a comment: a hand named "H2--stiff" made the file not XML.
    # The robot's name attribute keeps the name as written.
    commented = profile.name.replace("--", "- -").replace("--", "- -")
    return f"""<?xml version="1.0"?>
<!-- Generated by handctl from hand profile {commented} (digest {profile.digest[:12]}).
     Frame: origin at the index metacarpal joint, x along the fingers, y out of the palm, z up. -->
<robot name={quoteattr(profile.name)}>
{materials}  <link name="palm">
    <inertial><origin xyz="{_fmt(cx, cy, cz)}" rpy="0 0 0"/><mass value="{pm:.6g}"/>
      <inertia ixx="{ixx:.6g}" iyy="{iyy:.6g}" izz="{izz:.6g}" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual>{origin}<geometry>{box}</geometry><material name="palm"/></visual>
    <collision>{origin}<geometry>{box}</geometry></collision>
  </link>
{fingers}</robot>
"""
