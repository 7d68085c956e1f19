"""Stage "write", robot descriptions: URDF (+ loop file), MJCF, from a parameter file.

The finger as the tools outside spfinger know robots (:mod:`spfinger.kinematics.tree`):

- :func:`urdf_text`: the serial tree ``q1 → q2 → q3 → q4`` with the bell crank β and the
  two sliders, every hinge about its calibrated axis; the rods' ends as fixed frames
  (``l2_a`` on the slider, ``l2_b`` on the proximal link, …), the fingertip and the marker as
  frames. URDF cannot close a loop: the joint values must come from spfinger (or from a
  solver that enforces :func:`loops_text`). ``mimic=True`` couples q4 to q3 linearly
  (:func:`mimic_coupling`) for tools that know only ``<mimic>``; its error is stated.
- :func:`loops_text`: the closed-loop frame pairs of that URDF (YAML, metres): each rod a
  distance constraint between two frames.
- :func:`mjcf_text`: a MuJoCo model: the same tree, the rods as bodies with a ball joint at
  their driven end and a ``<connect>`` at the other, the abduction motor and the sliders as
  position actuators whose controls are the motor readings (rad, m), fingertip and marker
  as sites; a ``home`` keyframe at the motor offsets.

Units are SI (metres, radians) as URDF and MuJoCo expect; masses and inertias are
placeholders from printed-PLA capsules (no one has weighed the finger), stated in the files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import numpy as np

from spfinger.kinematics import FingerModel
from spfinger.kinematics.tree import (
    FingerTree,
    joint_values_from_motors,
    point_in_palm,
    poses_from_joint_values,
    tree_from_model,
)

__all__ = ["MimicCoupling", "loops_text", "mimic_coupling", "mjcf_qpos", "mjcf_text",
           "urdf_text"]

_MM = 1e-3            # the files are in metres
_DENSITY = 1250.0     # kg/m³, printed PLA (placeholder inertias)
_LINK_RADIUS = 4e-3   # m
_ROD_RADIUS = 0.75e-3

#: the links' visual/inertial segments: body → the point (mm, body frame) its segment
#: runs to from the body's origin
_SEGMENT_TO = {"proximal": "OD", "middle": "DG", "distal": "GI", "crank": "AB"}


def _f(x: float) -> str:
    return repr(float(x)) if x != 0 else "0"


def _v(v: np.ndarray, scale: float = _MM) -> str:
    return " ".join(_f(float(x) * scale) for x in v)


@dataclass(frozen=True)
class MimicCoupling:
    """The best linear ``q4 ≈ multiplier·q3 + offset`` over the finger's q3 range.

    Attributes
    ----------
    multiplier, offset : 1, rad.
    worst_joint_error : rad, max |q4 − fit| over the q3 range.
    worst_tip_error : mm, max fingertip displacement the fit causes over the motor box.
    """

    multiplier: float
    offset: float
    worst_joint_error: float
    worst_tip_error: float


def mimic_coupling(model: FingerModel, tree: FingerTree | None = None, samples: int = 721
                   ) -> MimicCoupling:
    """Fit the DIP's coupling to the PIP (loop 4, a function of q3 alone) over the q3
    range the motor box reaches, minimising the worst joint error (a minimax line: the
    coupling is not linear, and a least-squares line is worse at the ends, where the
    finger works); measure what it costs at the tip on a grid of the box."""
    from scipy.optimize import linprog

    tree = tree or tree_from_model(model)
    lo, hi = tree.limits["q3"]
    q3 = np.linspace(lo, hi, samples)
    q4 = model.distal_from_q3(q3)[0]
    A = np.stack([q3, np.ones_like(q3)], axis=1)
    # min t  s.t. |A (a, b) − q4| ≤ t
    ones = np.ones((samples, 1))
    lp = linprog(np.array([0.0, 0.0, 1.0]),
                 A_ub=np.vstack([np.hstack([A, -ones]), np.hstack([-A, -ones])]),
                 b_ub=np.concatenate([q4, -q4]), bounds=[(None, None)] * 3, method="highs")
    if not lp.success:  # cannot happen for a finite q4; fall back on least squares
        (a, b), *_ = np.linalg.lstsq(A, q4, rcond=None)
    else:
        a, b = lp.x[:2]
    joint_err = float(np.max(np.abs(A @ np.array([a, b]) - q4)))
    lim = np.asarray(model.params.limits, dtype=float)
    grid = np.stack(np.meshgrid(*[np.linspace(lo_, hi_, 11) for lo_, hi_ in lim],
                                indexing="ij"), axis=-1).reshape(-1, 3)
    values = joint_values_from_motors(model, grid)
    exact = model.evaluate(grid).tip
    values["q4"] = a * values["q3"] + b
    body, point = tree.sites["fingertip"]
    coupled = point_in_palm(poses_from_joint_values(tree, values), body, point)
    tip_err = float(np.max(np.linalg.norm(coupled - exact, axis=1)))
    return MimicCoupling(float(a), float(b), joint_err, tip_err)


# -- URDF ----------------------------------------------------------------------------------
def _rpy_z_to(d: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw of a rotation that takes z to the direction of ``d``."""
    d = d / np.linalg.norm(d)
    pitch = math.atan2(math.hypot(d[0], d[1]), d[2])
    yaw = math.atan2(d[1], d[0])
    return np.array([0.0, pitch, yaw])


def _segment(model: FingerModel, body: str) -> np.ndarray | None:
    name = _SEGMENT_TO.get(body)
    return None if name is None else np.asarray(model.params.vectors[name], dtype=float)


def _capsule_inertial(d_mm: np.ndarray | None, radius: float) -> tuple[float, np.ndarray,
                                                                         np.ndarray]:
    """Mass (kg), centre (m) and the 3×3 inertia (kg m², body axes) of a solid cylinder
    from the origin along ``d`` (a small sphere without one)."""
    if d_mm is None or np.linalg.norm(d_mm) < 1e-9:
        m = _DENSITY * 4.0 / 3.0 * math.pi * radius**3
        return m, np.zeros(3), np.eye(3) * 0.4 * m * radius**2
    d = np.asarray(d_mm) * _MM
    length = float(np.linalg.norm(d))
    m = _DENSITY * math.pi * radius**2 * length
    u = d / length
    along, across = 0.5 * m * radius**2, m * (3 * radius**2 + length**2) / 12.0
    inertia = across * np.eye(3) + (along - across) * np.outer(u, u)
    return m, d / 2.0, inertia


def _urdf_inertial(mass: float, com: np.ndarray, inertia: np.ndarray) -> list[str]:
    i = inertia
    return [
        "    <inertial>",
        f'      <origin xyz="{_v(com, 1.0)}" rpy="0 0 0"/>',
        f'      <mass value="{mass:.6g}"/>',
        f'      <inertia ixx="{i[0, 0]:.6g}" ixy="{i[0, 1]:.6g}" ixz="{i[0, 2]:.6g}" '
        f'iyy="{i[1, 1]:.6g}" iyz="{i[1, 2]:.6g}" izz="{i[2, 2]:.6g}"/>',
        "    </inertial>",
    ]


def _hinge_velocity(model: FingerModel, tree: FingerTree) -> dict[str, float]:
    """Each joint's top speed over the motor box at the motors' speed limits (rad/s, m/s)."""
    lim = np.asarray(model.params.limits, dtype=float)
    grid = np.stack(np.meshgrid(*[np.linspace(lo, hi, 5) for lo, hi in lim], indexing="ij"),
                    axis=-1).reshape(-1, 3)
    ev = model.evaluate(grid, motor_jacobian=True)
    assert ev.d_joints_d_motors is not None
    v = np.asarray(model.params.speed_limits, dtype=float)
    v = np.where(np.isfinite(v), v, 0.0)
    speed = np.max(np.abs(ev.d_joints_d_motors) @ v, axis=0)   # (5,) q1 q2 q3 q4 β
    out = {"q1": speed[0], "q2": speed[1], "q3": speed[2], "q4": speed[3], "beta": speed[4],
           "m2": v[1] * _MM, "m3": v[2] * _MM}
    return {k: float(x) if x > 0 else 1.0 for k, x in out.items()}


def urdf_text(model: FingerModel, *, name: str = "spfinger", source: str = "",
              mimic: bool = False, tree: FingerTree | None = None,
              coupling: MimicCoupling | None = None) -> str:
    """The URDF of ``model``'s finger (metres, radians).

    Parameters
    ----------
    model : the finger.
    name : the robot's name.
    source : where the parameters came from (stated in the file's comment).
    mimic : couple q4 to q3 by ``<mimic>`` (the best linear fit; error stated) instead of
        leaving q4 a joint of its own whose value spfinger (or a loop solver) supplies.
    tree, coupling : ``model``'s tree and DIP coupling, when the caller has them already
        (an export writing the URDF and its loop file computes them once).
    """
    tree = tree or tree_from_model(model)
    coupling = coupling or mimic_coupling(model, tree)
    speed = _hinge_velocity(model, tree)
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by spfinger (spfinger.calib.robot_files)"
        + (f" from {source}" if source else "") + ": do not edit.",
        "     Metres and radians. The finger's linkage closes four loops that URDF cannot",
        "     express: q1, q2, q3, q4, beta, m2, m3 are the tree's joints; give them the",
        "     values spfinger computes from the motors (joint_values_from_motors), or close",
        "     the loops with the companion loop file (each rod: a distance between the",
        "     frames <rod>_a and <rod>_b).",
        f"     DIP coupling, best linear fit over the motor box: q4 = {coupling.multiplier:.9g}"
        f" * q3 + {coupling.offset:.9g} rad;",
        f"     worst error {math.degrees(coupling.worst_joint_error):.4g} deg in q4, "
        f"{coupling.worst_tip_error:.4g} mm at the fingertip"
        + (" (this file uses it as <mimic>)." if mimic else " (not used: q4 is free)."),
        "     Joint limits: the range the motor box reaches. Masses and inertias are",
        "     placeholders (PLA capsules), not measured. -->",
        f"<robot name={quoteattr(name)}>",
    ]
    for b in tree.bodies:
        seg = _segment(model, b.name)
        mass, com, inertia = _capsule_inertial(seg, _LINK_RADIUS)
        lines.append(f"  <link name={quoteattr(b.name)}>")
        lines += _urdf_inertial(mass, com, inertia)
        if seg is not None:
            lines += [
                "    <visual>",
                f'      <origin xyz="{_v(seg / 2)}" rpy="{_v(_rpy_z_to(seg), 1.0)}"/>',
                f'      <geometry><cylinder radius="{_LINK_RADIUS}" '
                f'length="{_f(float(np.linalg.norm(seg)) * _MM)}"/></geometry>',
                "    </visual>",
            ]
        lines.append("  </link>")
    for b in tree.bodies:
        if b.parent is None:
            continue
        assert b.joint is not None and b.axis is not None
        lo, hi = tree.limits[b.joint]
        scale = _MM if b.kind == "slide" else 1.0
        pad = 0.02 * (hi - lo)
        kind = "prismatic" if b.kind == "slide" else "revolute"
        lines += [
            f"  <joint name={quoteattr(b.joint)} type=\"{kind}\">",
            f"    <parent link={quoteattr(b.parent)}/>",
            f"    <child link={quoteattr(b.name)}/>",
            f'    <origin xyz="{_v(b.origin)}" rpy="0 0 0"/>',
            f'    <axis xyz="{_v(b.axis, 1.0)}"/>',
            f'    <limit lower="{_f((lo - pad) * scale)}" upper="{_f((hi + pad) * scale)}" '
            f'effort="10" velocity="{speed[b.joint]:.6g}"/>',
        ]
        if mimic and b.joint == "q4":
            lines.append(f'    <mimic joint="q3" multiplier="{coupling.multiplier!r}" '
                         f'offset="{coupling.offset!r}"/>')
        lines.append("  </joint>")
    frames = [(f"{r.name}_a", r.body_a, r.point_a) for r in tree.rods]
    frames += [(f"{r.name}_b", r.body_b, r.point_b) for r in tree.rods]
    frames += [(site, body, point) for site, (body, point) in tree.sites.items()]
    for fname, body, point in frames:
        lines += [
            f"  <link name={quoteattr(fname)}/>",
            f"  <joint name={quoteattr(fname + '_frame')} type=\"fixed\">",
            f"    <parent link={quoteattr(body)}/>",
            f"    <child link={quoteattr(fname)}/>",
            f'    <origin xyz="{_v(point)}" rpy="0 0 0"/>',
            "  </joint>",
        ]
    lines += ["</robot>", ""]
    return "\n".join(lines)


def loops_text(model: FingerModel, *, urdf: str = "finger.urdf", source: str = "",
               tree: FingerTree | None = None, coupling: MimicCoupling | None = None) -> str:
    """The loop file of :func:`urdf_text`'s URDF (YAML): the frame pairs each rod holds at
    its length, metres; the assembly mode and the motors that drive the loops (``tree``,
    ``coupling``: as :func:`urdf_text` takes them)."""
    import yaml

    tree = tree or tree_from_model(model)
    coupling = coupling or mimic_coupling(model, tree)
    r = tree.abduction_ratio
    doc = {
        "schema": "spfinger.loops/1",
        "urdf": urdf,
        "source": source,
        "units": {"length": "m", "angle": "rad"},
        "loops": [
            {"name": rod.name, "type": "distance", "length": rod.length * _MM,
             "frame_a": f"{rod.name}_a", "frame_b": f"{rod.name}_b",
             "link_a": rod.body_a, "xyz_a": [float(x) * _MM for x in rod.point_a],
             "link_b": rod.body_b, "xyz_b": [float(x) * _MM for x in rod.point_b]}
            for rod in tree.rods
        ],
        "actuated": [
            {"joint": "q1", "motor": "m1",
             "map": f"q1 = {r!r} * (m1 - {float(tree.offsets[0])!r}) (m1 in rad)"},
            {"joint": "m2", "motor": "m2",
             "map": f"m2_joint = (m2 - {float(tree.offsets[1])!r} mm) / 1000"},
            {"joint": "m3", "motor": "m3",
             "map": f"m3_joint = (m3 - {float(tree.offsets[2])!r} mm) / 1000"},
        ],
        "branches": [int(b) for b in model.branches],
        "dip_coupling": {"joint": "q4", "of": "q3", "multiplier": coupling.multiplier,
                         "offset": coupling.offset,
                         "worst_joint_error_rad": coupling.worst_joint_error,
                         "worst_tip_error_m": coupling.worst_tip_error * _MM},
    }
    head = ("# Generated by spfinger: the closed loops of the finger's URDF. Each loop is a rod\n"
            "# with a ball at each end: |frame_a - frame_b| = length.\n")
    return head + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


# -- MJCF ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class _MjcfSettings:
    timestep: float = 5e-4
    kp_hinge: float = 2.0        # N m per rad of m1 travel (through the gear)
    kp_slide: float = 2000.0     # N/m
    damping: float = 1e-4
    armature: float = 1e-6


def _ball_quat(d: np.ndarray) -> np.ndarray:
    """The quaternion (w, x, y, z) of the shortest turn taking z to ``d``."""
    d = d / np.linalg.norm(d)
    axis = np.array([-d[1], d[0], 0.0])     # z × d
    s = float(np.linalg.norm(axis))
    angle = math.atan2(s, float(d[2]))
    if s < 1e-15:
        return np.array([1.0, 0.0, 0.0, 0.0]) if d[2] > 0 else np.array([0.0, 1.0, 0.0, 0.0])
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis / s])


def _mjcf_joint_order(tree: FingerTree) -> list[str]:
    """The joints in the order MuJoCo numbers them (the bodies' depth-first order as
    written by :func:`mjcf_text`; each rod's ball after its body's own joint)."""
    order: list[str] = []

    def walk(body: str) -> None:
        b = tree.body(body)
        if b.joint is not None:
            order.append(b.joint)
        for rod in tree.rods:
            if rod.body_a == body:
                order.append(f"{rod.name}_ball")
        for child in tree.bodies:
            if child.parent == body:
                walk(child.name)

    walk("palm")
    return order


def mjcf_qpos(model: FingerModel, motors: object, tree: FingerTree | None = None
              ) -> np.ndarray:
    """MuJoCo ``qpos`` (in :func:`mjcf_text`'s model) of the finger at motor readings
    ``motors`` (3,): the joints spfinger solves, each rod's ball turned to meet its far end
    (``tree``: ``model``'s, when the caller has it)."""
    tree = tree or tree_from_model(model)
    values = joint_values_from_motors(model, np.asarray(motors, dtype=float)[None, :])
    poses = poses_from_joint_values(tree, values)
    out: list[float] = []
    for joint in _mjcf_joint_order(tree):
        if joint.endswith("_ball"):
            rod = next(r for r in tree.rods if f"{r.name}_ball" == joint)
            start = point_in_palm(poses, rod.body_a, rod.point_a)[0]
            end = point_in_palm(poses, rod.body_b, rod.point_b)[0]
            R = poses[rod.body_a][0][0]
            out += list(_ball_quat(R.T @ (end - start)))
        else:
            out.append(float(values[joint][0]) * (_MM if joint in ("m2", "m3") else 1.0))
    return np.asarray(out)


def mjcf_text(model: FingerModel, *, name: str = "spfinger", source: str = "") -> str:
    """The MJCF of ``model``'s finger (metres, radians).

    The motors are position actuators whose controls are the motor readings in their own
    units made SI (m1 rad; m2, m3 m — not mm): ``<general>`` with the zero offset and the
    abduction ratio folded in, so ``ctrl = (m1, m2/1000, m3/1000)`` holds the pose of
    ``spfinger fk m1,m2,m3``. Gravity is off and collisions are not modelled.
    """
    tree = tree_from_model(model)
    s = _MjcfSettings()
    o, r = tree.offsets, tree.abduction_ratio
    lim = np.asarray(model.params.limits, dtype=float)
    home = mjcf_qpos(model, o, tree)
    lines = [
        "<!-- Generated by spfinger (spfinger.calib.robot_files)"
        + (f" from {source}" if source else "") + ": do not edit.",
        "     Metres and radians. Controls are the motor readings: m1 rad, m2 and m3 in m.",
        "     Each rod is a body with a ball joint at its driven end and a <connect> at the",
        "     other. Masses are placeholders (PLA capsules); gravity off; no collisions. -->",
        f"<mujoco model={quoteattr(name)}>",
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{s.timestep}" gravity="0 0 0" integrator="implicitfast" '
        'solver="Newton" iterations="100" tolerance="1e-12"/>',
        "  <default>",
        f'    <geom contype="0" conaffinity="0" density="{_DENSITY}" rgba="0.8 0.8 0.85 1"/>',
        f'    <joint damping="{s.damping}" armature="{s.armature}"/>',
        '    <equality solref="0.004 1"/>',
        "  </default>",
        "  <worldbody>",
    ]

    def geom_to(point: np.ndarray | None, radius: float, indent: str) -> list[str]:
        if point is None or np.linalg.norm(point) < 1e-9:
            return [f'{indent}<geom type="sphere" size="{radius}"/>']
        return [f'{indent}<geom type="capsule" size="{radius}" fromto="0 0 0 {_v(point)}"/>']

    def walk(body_name: str, depth: int) -> list[str]:
        b = tree.body(body_name)
        ind = "  " * (depth + 2)
        out = [f"{ind}<body name={quoteattr(b.name)} pos=\"{_v(b.origin)}\">"]
        inner = ind + "  "
        if b.joint is not None:
            assert b.axis is not None
            kind = "slide" if b.kind == "slide" else "hinge"
            lo, hi = tree.limits[b.joint]
            scale = _MM if kind == "slide" else 1.0
            pad = 0.05 * (hi - lo)
            out.append(f'{inner}<joint name={quoteattr(b.joint)} type="{kind}" '
                       f'axis="{_v(b.axis, 1.0)}" range="{_f((lo - pad) * scale)} '
                       f'{_f((hi + pad) * scale)}"/>')
        out += geom_to(_segment(model, b.name), _LINK_RADIUS, inner)
        for site, (sbody, point) in tree.sites.items():
            if sbody == b.name:
                out.append(f'{inner}<site name={quoteattr(site)} pos="{_v(point)}" '
                           'size="0.001"/>')
        for rod in tree.rods:
            if rod.body_b == b.name:
                out.append(f'{inner}<site name="{rod.name}_b" pos="{_v(rod.point_b)}" '
                           'size="0.0005"/>')
        for rod in tree.rods:
            if rod.body_a == b.name:
                out += [
                    f'{inner}<body name="rod_{rod.name}" pos="{_v(rod.point_a)}">',
                    f'{inner}  <joint name="{rod.name}_ball" type="ball"/>',
                    f'{inner}  <geom type="capsule" size="{_ROD_RADIUS}" '
                    f'fromto="0 0 0 0 0 {_f(rod.length * _MM)}"/>',
                    f'{inner}  <site name="{rod.name}_a" pos="0 0 {_f(rod.length * _MM)}" '
                    'size="0.0005"/>',
                    f"{inner}</body>",
                ]
        for child in tree.bodies:
            if child.parent == b.name:
                out += walk(child.name, depth + 1)
        out.append(f"{ind}</body>")
        return out

    lines += walk("palm", 0)
    lines += ["  </worldbody>", "  <equality>"]
    lines += [f'    <connect name="{rod.name}" site1="{rod.name}_a" site2="{rod.name}_b"/>'
              for rod in tree.rods]
    lines += ["  </equality>", "  <actuator>"]
    # about critically damped for the linkage's inertia as each motor sees it (~1e-4 kg m²
    # at the abduction, ~1e-2 kg at a slider, from the placeholder masses)
    kv_h, kv_s = 2 * math.sqrt(s.kp_hinge * 1e-4), 2 * math.sqrt(s.kp_slide * 1e-2)
    # force = kp (ctrl − o − gear·q): gainprm kp, biasprm (−kp·o, −kp, −kv)
    for k, (joint, gear, kp, kv) in enumerate((("q1", 1.0 / r, s.kp_hinge, kv_h),
                                              ("m2", 1.0, s.kp_slide, kv_s),
                                              ("m3", 1.0, s.kp_slide, kv_s))):
        scale = 1.0 if k == 0 else _MM
        lines.append(
            f'    <general name="m{k + 1}" joint="{joint}" gear="{gear!r}" '
            f'ctrlrange="{_f(lim[k, 0] * scale)} {_f(lim[k, 1] * scale)}" '
            f'gainprm="{kp}" biastype="affine" '
            f'biasprm="{_f(-kp * o[k] * scale)} {-kp} {-kv:.6g}"/>')
    lines += ["  </actuator>", "  <keyframe>",
              f'    <key name="home" qpos="{" ".join(_f(x) for x in home)}" '
              f'ctrl="{_f(o[0])} {_f(o[1] * _MM)} {_f(o[2] * _MM)}"/>',
              "  </keyframe>", "</mujoco>", ""]
    return "\n".join(lines)
