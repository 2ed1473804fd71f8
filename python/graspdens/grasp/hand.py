"""Barrett BH8-style hand as MJCF, built from GraspIt!'s Barrett dimensions (SPEC §6).

Hand frame (GraspIt convention): origin at the centre of the palm face, approach direction +z,
fingers fully open at zero flexion. Numbers (GraspIt's Barrett model, here in metres):

* knuckles (spread axes, parallel to z) of fingers 1 and 2 at (±0.025, 0, −0.001); finger 3 has
  no spread and its flexion joint sits at (0, −0.050, −0.001);
* spread link a = 0.050 (fingers 1–2 only), spread range 0–π, finger 1 and 2 turn by the same
  angle in opposite senses, swinging outwards (at 0 both oppose finger 3; at π/2 they oppose
  each other);
* proximal link a = 0.070, flexion 0–144° with a fixed +5° offset;
* distal link a = 0.055, angle = flexion/3 + 40° relative to the proximal link;
* palm ≈ 0.089 m across.

The collision shapes are our own (GraspIt's meshes are GPL): the palm is a cylinder of radius
0.0445 m whose top face is the palm face (z = 0); each link is a box spanning its DH length,
centred on the flexion plane, whose +z face (local frame) is the grasping face. At zero flexion
the links point radially outwards, 5° (proximal) and 45° (distal) above the palm plane;
flexion turns them about the joint's −y axis, towards +z and then over the palm.

Joint coordinates (all radians, zero = fully open):
``spread`` (fingers 1–2, the same value on both hinges), ``f{k}_prox`` ∈ [0, 144°] (flexion),
``f{k}_dist`` ∈ [0, 48°] (distal angle beyond its 40° offset; flexion/3 while coupled).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["BarrettGeometry", "BARRETT", "hand_body_xml", "hand_mjcf", "FINGERS", "LINKS"]

FINGERS = (1, 2, 3)
#: Names of the collision geoms, in the order used for contacts' ``link`` index.
LINKS = ("palm", "f1_prox", "f1_dist", "f2_prox", "f2_dist", "f3_prox", "f3_dist")


@dataclass(frozen=True)
class BarrettGeometry:
    """Dimensions of the hand (m, rad). Defaults: GraspIt!'s Barrett BH8 model (SPEC §6)."""

    knuckle_f1: tuple = (0.025, 0.0, -0.001)
    knuckle_f2: tuple = (-0.025, 0.0, -0.001)
    knuckle_f3: tuple = (0.0, -0.050, -0.001)
    spread_link: float = 0.050
    spread_range: tuple = (0.0, math.pi)
    proximal_length: float = 0.070
    proximal_range: tuple = (0.0, math.radians(144.0))
    proximal_offset: float = math.radians(5.0)
    distal_length: float = 0.055
    distal_offset: float = math.radians(40.0)
    distal_ratio: float = 1.0 / 3.0
    palm_radius: float = 0.0445
    palm_depth: float = 0.060
    # Link cross-sections (width across the finger, thickness along the closing direction).
    proximal_width: float = 0.024
    proximal_thickness: float = 0.016
    distal_width: float = 0.022
    distal_thickness: float = 0.014

    @property
    def distal_range(self) -> tuple:
        return (0.0, self.proximal_range[1] * self.distal_ratio)

    def proximal_reach(self) -> float:
        """Farthest proximal-link point from its flexion axis (m)."""
        return math.hypot(self.proximal_length, self.proximal_thickness / 2, self.proximal_width / 2)

    def distal_reach(self) -> float:
        """Farthest distal-link point from the distal joint axis (m)."""
        return math.hypot(self.distal_length, self.distal_thickness / 2, self.distal_width / 2)


BARRETT = BarrettGeometry()


def _f(x: float) -> str:
    return f"{x:.9g}"


def _vec(v) -> str:
    return " ".join(_f(float(x)) for x in v)


def _axis_angle_quat(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def _finger_xml(g: BarrettGeometry, k: int, margin: float, indent: str) -> str:
    """One finger: (spread hinge →) proximal hinge → distal hinge, each with a box geom."""
    knuckle = {1: g.knuckle_f1, 2: g.knuckle_f2, 3: g.knuckle_f3}[k]
    # Base frame: local +x points radially outwards along the spread link at zero spread.
    # Fingers 1-2 start pointing +y (opposing finger 3, which points -y).
    yaw = {1: math.pi / 2, 2: math.pi / 2, 3: -math.pi / 2}[k]
    # Spread swings finger 1 (x > 0) towards +x: rotation -s about z; finger 2 the mirror.
    spread_axis = {1: "0 0 -1", 2: "0 0 1"}.get(k)
    a1 = g.spread_link if k in (1, 2) else 0.0
    flex = "0 -1 0"  # closing turns local +x towards +z (approach)
    hp, wp, tp = g.proximal_length / 2, g.proximal_width / 2, g.proximal_thickness / 2
    hd, wd, td = g.distal_length / 2, g.distal_width / 2, g.distal_thickness / 2
    geom = f'contype="1" conaffinity="0" margin="{_f(margin)}" gap="0"'
    lo, hi = g.proximal_range
    dlo, dhi = g.distal_range
    i2, i3, i4 = indent + "  ", indent + "    ", indent + "      "
    lines = [f'{indent}<body name="f{k}_base" pos="{_vec(knuckle)}" '
             f'quat="{_vec(_axis_angle_quat((0, 0, 1), yaw))}">']
    # The knuckle has no collision shape (it lies inside the palm); a token inertia keeps
    # MuJoCo's compiler happy about a moving body without geoms.
    lines.append(f'{i2}<inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>')
    if spread_axis is not None:
        slo, shi = g.spread_range
        lines.append(f'{i2}<joint name="f{k}_spread" type="hinge" axis="{spread_axis}" '
                     f'range="{_f(slo)} {_f(shi)}" limited="true"/>')
    lines += [
        f'{i2}<body name="f{k}_prox" pos="{_f(a1)} 0 0" '
        f'quat="{_vec(_axis_angle_quat((0, -1, 0), g.proximal_offset))}">',
        f'{i3}<joint name="f{k}_prox" type="hinge" axis="{flex}" range="{_f(lo)} {_f(hi)}" limited="true"/>',
        f'{i3}<geom name="f{k}_prox" type="box" pos="{_f(hp)} 0 0" size="{_f(hp)} {_f(wp)} {_f(tp)}" '
        f'rgba="0.45 0.45 0.5 1" {geom}/>',
        f'{i3}<body name="f{k}_dist" pos="{_f(g.proximal_length)} 0 0" '
        f'quat="{_vec(_axis_angle_quat((0, -1, 0), g.distal_offset))}">',
        f'{i4}<joint name="f{k}_dist" type="hinge" axis="{flex}" range="{_f(dlo)} {_f(dhi)}" limited="true"/>',
        f'{i4}<geom name="f{k}_dist" type="box" pos="{_f(hd)} 0 0" size="{_f(hd)} {_f(wd)} {_f(td)}" '
        f'rgba="0.55 0.55 0.6 1" {geom}/>',
        f'{i3}</body>',
        f'{i2}</body>',
        f'{indent}</body>',
    ]
    return "\n".join(lines)


def hand_body_xml(geometry: BarrettGeometry = BARRETT, *, margin: float = 0.0,
                  name: str = "hand", freejoint: bool = True, indent: str = "    ") -> str:
    """The hand as an MJCF ``<body>`` (to paste into a ``<worldbody>``).

    ``margin`` (m) is MuJoCo's contact margin of every hand geom: pairs closer than it are
    reported with their (positive) distance, which the simulator uses to step safely.
    Hand geoms collide with geoms of ``conaffinity`` 1 and never with each other.
    """
    g = geometry
    i2 = indent + "  "
    geom = f'contype="1" conaffinity="0" margin="{_f(margin)}" gap="0"'
    parts = [f'{indent}<body name="{name}">']
    if freejoint:
        parts.append(f'{i2}<freejoint name="{name}_root"/>')
    parts.append(f'{i2}<site name="palm_face" pos="0 0 0" size="0.002"/>')
    parts.append(f'{i2}<geom name="palm" type="cylinder" pos="0 0 {_f(-g.palm_depth / 2)}" '
                 f'size="{_f(g.palm_radius)} {_f(g.palm_depth / 2)}" rgba="0.65 0.65 0.7 1" {geom}/>')
    for k in FINGERS:
        parts.append(_finger_xml(g, k, margin, i2))
    parts.append(f"{indent}</body>")
    return "\n".join(parts)


def hand_mjcf(geometry: BarrettGeometry = BARRETT, *, margin: float = 0.0) -> str:
    """A standalone MJCF model of the floating hand (no gravity, kinematic use)."""
    return "\n".join([
        '<mujoco model="barrett_bh8">',
        '  <!-- Generated by graspdens.grasp.hand from GraspIt! Barrett dimensions (SPEC §6). -->',
        '  <compiler angle="radian" autolimits="true"/>',
        '  <option gravity="0 0 0"/>',
        '  <default><geom density="1000"/></default>',
        '  <worldbody>',
        hand_body_xml(geometry, margin=margin),
        '  </worldbody>',
        '</mujoco>',
        '',
    ])
