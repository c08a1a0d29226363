"""Procedural reference motions for the eight STRIDE behaviours (thesis ch. 4, §4.5.1).

The thesis trains eight locomotion styles — {Run, Jaunty-Walk, Stomp-Walk, Crouch-Walk, Limp-Walk,
Stoop-Walk, Joyful-Walk, Walk} — against style discriminators fed with 1–3 s clips retargeted from the
LAFAN1 mocap set (Harvey et al. 2020).  LAFAN1 cannot be downloaded here, so this module *synthesises*
kinematic reference clips for the Brax humanoid (:mod:`jaxprior.envs.humanoid`) from a small set of
interpretable gait parameters (:class:`GaitParams`, one preset per behaviour in :data:`PRESETS`).
Real mocap can replace them through :func:`jaxprior.stride.motion.bvh.retarget`, which yields the same
:class:`MotionClip`.  This is a deviation from the thesis' data, named here and in the report.

How a clip is built (all in the world frame, walking along ``+x``, Z up):

1. **Timing.**  A gait cycle lasts ``2 / cadence`` s.  With phase ``φ`` (in cycles), the right foot
   touches down at ``φ ≡ 0`` and the left at ``φ ≡ ½`` — the legs are half a cycle apart.  Each foot is
   on the ground for the fraction ``duty_factor`` of its cycle (``> ½``: double support, a walk;
   ``< ½``: a flight phase, a run).
2. **Upper body.**  The torso (the root body) leans by ``torso_pitch`` and rocks by ``torso_roll``; the
   pelvis is set to ``pelvis_pitch`` through ``abdomen_y``, twists with the stride through
   ``abdomen_z`` and is kept level through ``abdomen_x``.  The root moves forward at the constant speed
   ``stride_length · cadence / 2`` (so a foot advances one stride per cycle), shifts sideways over the
   stance foot (``lateral_sway``); its height is set in step 4.
3. **Feet.**  A stance foot is *planted*: its sphere touches the ground (centre at the foot radius) at a
   fixed point, below the hip at mid-stance (+ ``foot_forward``).  A swing foot moves to the next
   footfall along a minimum-jerk profile (zero velocity and acceleration at lift-off and touch-down,
   Flash & Hogan 1985) and rises by ``foot_clearance`` along a bump ``u^a (1 − u)^b`` peaking at
   ``swing_apex`` (exponents above 2, so the foot path is C² across the stance/swing switch).
4. **Root height.**  For each foot, the highest root that keeps it reachable is
   ``foot_z + √(D² − Δx² − Δy²)`` minus the hip's offset from the root, with ``D`` the hip–ankle
   distance at a knee bend of ``knee_flexion`` for a stance foot (so larger values crouch) and of
   0.1 rad for a swing foot.  The lowest of these limits over the cycle is, in stance, the
   inverted-pendulum arc of a walk.  The root height is that curve plus ``vertical_bounce`` at step
   frequency (highest at mid-stance for walks, lowest for runs: spring–mass), smoothed with a periodic
   Gaussian of 0.03 cycle and shifted vertically until it touches the limit at one point of the cycle
   and stays below it elsewhere.  It is periodic and smooth by construction.
   A stride too long for the leg raises a ``ValueError``.
5. **Legs by inverse kinematics.**  The hip and knee angles that put each foot centre on its target come
   from an exact two-link solution in the hip frame: ``hip_x`` tilts the leg plane onto the target,
   then the knee angle follows from the law of cosines and ``hip_y`` aligns the leg with the target
   (``hip_z`` stays 0: the humanoid has no ankle, so a toe-out would turn the whole shin).
6. **Arms.**  Each upper arm swings fore–aft opposite to its leg (``arm_swing`` about ``arm_forward``,
   raised by ``arm_abduction``); the two shoulder hinges that point the upper arm along that direction
   are solved in closed form, and the elbow bends by ``elbow_flexion``.
7. **Limits and velocities.**  All angles are clipped to the MJCF ranges; velocities are finite
   differences (:func:`make_clip`).

``asymmetry = a`` (Limp-Walk) impairs the right leg: a shorter stance on it (duty factor × ``1 − 0.35a``),
a lower swing (clearance × ``1 − a/2``), a footfall ``0.12a`` stride short, and a lean of the torso over
it.

The stance feet stay planted up to float32 round-off wherever no joint limit is hit; the presets are
chosen so that they are not (``tests/test_motions.py`` measures the stance-foot slip of every preset
with forward kinematics).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from pathlib import Path

import jax
import numpy as np
from flax import struct

from jaxprior.core.config import field, validate
from jaxprior.envs import humanoid as H
from jaxprior.envs import rotations as rot

#: The eight behaviours of thesis §4.5.1, in the thesis' Order-1 curriculum order (root = Run).
BEHAVIOURS: tuple[str, ...] = (
    "Run",
    "Jaunty-Walk",
    "Stomp-Walk",
    "Crouch-Walk",
    "Limp-Walk",
    "Stoop-Walk",
    "Joyful-Walk",
    "Walk",
)


# --------------------------------------------------------------------------------------------------
# Clips
# --------------------------------------------------------------------------------------------------


@struct.dataclass
class MotionClip:
    """A kinematic reference clip on the Brax humanoid (a pytree; ``fps`` and ``name`` are static).

    Attributes (``T`` frames):
      root_pos: ``(T, 3)`` torso position, world frame, metres.
      root_quat: ``(T, 4)`` torso orientation, wxyz (MuJoCo's order).
      joint_pos: ``(T, 17)`` hinge angles in :data:`jaxprior.envs.humanoid.JOINT_NAMES` order, radians.
      root_lin_vel: ``(T, 3)`` finite-difference root velocity, world frame.
      root_ang_vel: ``(T, 3)`` finite-difference root angular velocity, *world* frame
        (:meth:`qvel` converts it to MuJoCo's body-frame convention).
      joint_vel: ``(T, 17)`` finite-difference joint velocities.
      fps: frames per second.
      name: behaviour or source name.

    :func:`make_clip` stores float32 NumPy arrays (clips are built offline); as pytree leaves they
    become JAX arrays wherever they enter ``jit``.
    """

    root_pos: jax.Array
    root_quat: jax.Array
    joint_pos: jax.Array
    root_lin_vel: jax.Array
    root_ang_vel: jax.Array
    joint_vel: jax.Array
    fps: float = struct.field(pytree_node=False)
    name: str = struct.field(pytree_node=False, default="clip")

    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    def qpos(self) -> jax.Array:
        """``(T, 24)`` MuJoCo positions."""
        return H.pose_to_qpos(self.root_pos, self.root_quat, self.joint_pos)

    def qvel(self) -> jax.Array:
        """``(T, 23)`` MuJoCo velocities (root angular velocity in the root body frame)."""
        return H.velocities_to_qvel(self.root_quat, self.root_lin_vel, self.root_ang_vel, self.joint_vel)


def make_clip(root_pos, root_quat, joint_pos, fps: float, name: str = "clip") -> MotionClip:
    """Build a :class:`MotionClip` from poses, with finite-difference velocities.

    Raises ``ValueError`` naming the offending field if a shape is wrong or a value is not finite.
    """
    if not (isinstance(fps, numbers.Real) and fps > 0 and math.isfinite(fps)):
        raise ValueError(f"make_clip({name}): fps must be a positive number, got {fps!r}")
    root_pos = np.asarray(root_pos, np.float32)
    root_quat = np.asarray(root_quat, np.float32)
    joint_pos = np.asarray(joint_pos, np.float32)
    t = root_pos.shape[0] if root_pos.ndim else 0
    for label, arr, width in (
        ("root_pos", root_pos, 3),
        ("root_quat", root_quat, 4),
        ("joint_pos", joint_pos, H.NUM_JOINTS),
    ):
        if arr.ndim != 2 or arr.shape != (t, width):
            raise ValueError(f"make_clip({name}): {label} must have shape (T={t}, {width}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"make_clip({name}): {label} has non-finite values")
    if t < 2:
        raise ValueError(f"make_clip({name}): a clip needs at least 2 frames, got {t}")
    root_quat = np.array(rot.quat_normalize(root_quat), np.float32)
    # Keep the quaternion track on one hemisphere so that interpolation and differences are continuous.
    flips = np.cumprod(np.where(np.sum(root_quat[1:] * root_quat[:-1], axis=-1) < 0, -1.0, 1.0))
    root_quat[1:] *= flips[:, None].astype(np.float32)
    dt = 1.0 / float(fps)
    return MotionClip(
        root_pos=root_pos,
        root_quat=root_quat,
        joint_pos=joint_pos,
        root_lin_vel=rot.finite_difference(root_pos, dt),
        root_ang_vel=rot.angular_velocity(root_quat, dt),
        joint_vel=rot.finite_difference(joint_pos, dt),
        fps=float(fps),
        name=name,
    )


def resample_clip(clip: MotionClip, fps: float) -> MotionClip:
    """Resample ``clip`` to ``fps`` over the same time span (linear for positions and angles, slerp for
    the root orientation), then recompute the velocities.  Use it to match the env's control rate
    (:data:`jaxprior.envs.humanoid.CONTROL_FPS`) before building AMP transitions."""
    if fps <= 0:
        raise ValueError(f"resample_clip({clip.name}): fps must be positive, got {fps}")
    n = max(2, int(math.floor(clip.duration * fps + 1e-6)) + 1)
    src = np.arange(n) / fps * clip.fps  # fractional source frame of each new frame
    i0 = np.clip(np.floor(src).astype(int), 0, clip.num_frames - 2)
    w = np.clip(src - i0, 0.0, 1.0).astype(np.float32)

    def lerp(a):
        a = np.asarray(a)
        return a[i0] * (1 - w[:, None]) + a[i0 + 1] * w[:, None]

    quat = rot.quat_slerp(np.asarray(clip.root_quat)[i0], np.asarray(clip.root_quat)[i0 + 1], w)
    return make_clip(lerp(clip.root_pos), quat, lerp(clip.joint_pos), fps, clip.name)


def transform_clip(clip: MotionClip, yaw: float = 0.0, offset=(0.0, 0.0)) -> MotionClip:
    """Rotate a clip about the world ``z`` axis by ``yaw`` (through the origin) and shift it on the ground."""
    q = rot.quat_from_yaw(np.asarray(yaw, np.float64))
    pos = rot.quat_rotate(q, np.asarray(clip.root_pos, np.float64)) + np.asarray([offset[0], offset[1], 0.0])
    quat = rot.quat_mul(q, np.asarray(clip.root_quat, np.float64))
    return make_clip(pos, quat, clip.joint_pos, clip.fps, clip.name)


# --------------------------------------------------------------------------------------------------
# Gait parameters
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GaitParams:
    """Interpretable parameters of a procedural gait (see the module docstring for how each is used)."""

    cadence: float = field(1.8, doc="Steps per second; two steps make one gait cycle.", low=0.5, high=4.0)
    stride_length: float = field(
        0.9,
        doc="Distance travelled per gait cycle (two steps), m; speed = stride_length * cadence / 2.",
        low=0.0,
        high=3.0,
    )
    duty_factor: float = field(
        0.62,
        doc="Fraction of its cycle a foot is on the ground: > 0.5 double support (walk), < 0.5 flight (run).",
        low=0.2,
        high=0.85,
    )
    knee_flexion: float = field(
        0.2,
        doc="Least knee bend of a stance leg (rad); sets the root height, so larger values crouch.",
        low=0.04,
        high=1.6,
    )
    foot_clearance: float = field(
        0.08, doc="Apex height of the swing foot above its ground contact (m).", low=0.0, high=0.5
    )
    swing_apex: float = field(
        0.5,
        doc="Where in the swing the foot is highest (fraction of the swing); < 0.5 lifts the heel early.",
        low=0.3,
        high=0.7,
    )
    step_width: float = field(
        0.2, doc="Lateral distance between the left and right foot tracks (m).", low=0.0, high=0.5
    )
    foot_forward: float = field(
        0.02, doc="Forward offset of the planted foot from below the hip at mid-stance (m).", low=-0.3, high=0.3
    )
    torso_pitch: float = field(0.05, doc="Forward lean of the torso, the root body (rad).", low=-0.5, high=1.2)
    pelvis_pitch: float = field(
        0.1, doc="Forward tilt of the pelvis (rad); abdomen_y takes the difference to torso_pitch.", low=-0.5, high=0.8
    )
    vertical_bounce: float = field(
        0.0,
        doc="Extra vertical oscillation of the root at step frequency on top of the stance-leg arc (m).",
        low=0.0,
        high=0.15,
    )
    lateral_sway: float = field(
        0.02, doc="Amplitude of the root's sideways shift over the stance foot (m).", low=0.0, high=0.15
    )
    pelvis_twist: float = field(
        0.08, doc="Amplitude of pelvis yaw (abdomen_z) bringing the leading leg's hip forward (rad).", low=0.0, high=0.6
    )
    torso_roll: float = field(
        0.0, doc="Amplitude of the torso rocking towards the stance leg (rad).", low=0.0, high=0.4
    )
    arm_swing: float = field(
        0.3, doc="Amplitude of the upper arms' fore-aft swing, opposite to the same-side leg (rad).", low=0.0, high=1.2
    )
    arm_forward: float = field(
        0.15, doc="Mean forward angle of the upper arms from hanging down (rad).", low=-0.5, high=1.5
    )
    arm_abduction: float = field(0.2, doc="Sideways raise of the upper arms (rad).", low=0.0, high=1.2)
    elbow_flexion: float = field(
        0.6,
        doc="Mean elbow bend from a straight arm (rad); the model's elbow allows about 0.34..2.78.",
        low=0.34,
        high=2.78,
    )
    asymmetry: float = field(
        0.0,
        doc="Impairment of the right leg, 0 = none .. 1 = strong limp (short stance, low swing, short step, lean).",
        low=0.0,
        high=1.0,
    )

    def __post_init__(self):
        validate(self)

    @property
    def speed(self) -> float:
        """Forward speed of the root, m/s."""
        return self.stride_length * self.cadence / 2.0

    @property
    def period(self) -> float:
        """Seconds per gait cycle (two steps)."""
        return 2.0 / self.cadence


#: One preset per behaviour.  The numbers are ours (no values are given in the thesis); they are set so
#: that the styles differ in the ways their names say and no preset hits a joint limit of the legs.
PRESETS: dict[str, GaitParams] = {
    "Walk": GaitParams(),
    "Run": GaitParams(
        cadence=2.8,
        stride_length=1.5,
        duty_factor=0.36,
        knee_flexion=0.3,
        foot_clearance=0.22,
        swing_apex=0.38,
        step_width=0.14,
        foot_forward=0.04,
        torso_pitch=0.15,
        pelvis_pitch=0.02,
        vertical_bounce=0.025,
        lateral_sway=0.01,
        pelvis_twist=0.12,
        arm_swing=0.55,
        arm_forward=0.35,
        arm_abduction=0.2,
        elbow_flexion=1.5,
    ),
    "Jaunty-Walk": GaitParams(
        cadence=2.1,
        stride_length=0.95,
        duty_factor=0.58,
        knee_flexion=0.25,
        foot_clearance=0.13,
        swing_apex=0.45,
        step_width=0.18,
        torso_pitch=-0.04,
        pelvis_pitch=-0.08,
        vertical_bounce=0.04,
        lateral_sway=0.035,
        pelvis_twist=0.18,
        torso_roll=0.08,
        arm_swing=0.45,
        arm_forward=0.2,
        arm_abduction=0.25,
        elbow_flexion=0.9,
    ),
    "Stomp-Walk": GaitParams(
        cadence=1.4,
        stride_length=0.85,
        duty_factor=0.62,
        knee_flexion=0.3,
        foot_clearance=0.24,
        swing_apex=0.42,
        step_width=0.26,
        torso_pitch=0.12,
        pelvis_pitch=0.0,
        vertical_bounce=0.015,
        lateral_sway=0.05,
        pelvis_twist=0.05,
        torso_roll=0.12,
        arm_swing=0.15,
        arm_forward=0.1,
        arm_abduction=0.35,
        elbow_flexion=1.2,
    ),
    "Crouch-Walk": GaitParams(
        cadence=1.7,
        stride_length=0.75,
        duty_factor=0.65,
        knee_flexion=1.0,
        foot_clearance=0.07,
        swing_apex=0.5,
        step_width=0.24,
        foot_forward=0.06,
        torso_pitch=0.35,
        pelvis_pitch=0.2,
        vertical_bounce=0.01,
        lateral_sway=0.02,
        pelvis_twist=0.06,
        arm_swing=0.2,
        arm_forward=0.45,
        arm_abduction=0.25,
        elbow_flexion=1.3,
    ),
    "Limp-Walk": GaitParams(
        cadence=1.5,
        stride_length=0.7,
        duty_factor=0.66,
        knee_flexion=0.25,
        foot_clearance=0.07,
        swing_apex=0.5,
        step_width=0.24,
        torso_pitch=0.08,
        pelvis_pitch=-0.02,
        vertical_bounce=0.02,
        lateral_sway=0.04,
        pelvis_twist=0.06,
        arm_swing=0.2,
        arm_forward=0.15,
        arm_abduction=0.3,
        elbow_flexion=0.7,
        asymmetry=0.7,
    ),
    "Stoop-Walk": GaitParams(
        cadence=1.7,
        stride_length=0.7,
        duty_factor=0.64,
        knee_flexion=0.45,
        foot_clearance=0.07,
        swing_apex=0.5,
        step_width=0.22,
        foot_forward=0.08,
        torso_pitch=0.75,
        pelvis_pitch=0.3,
        vertical_bounce=0.01,
        lateral_sway=0.02,
        pelvis_twist=0.05,
        arm_swing=0.15,
        arm_forward=0.7,
        arm_abduction=0.15,
        elbow_flexion=0.8,
    ),
    "Joyful-Walk": GaitParams(
        cadence=2.3,
        stride_length=1.0,
        duty_factor=0.55,
        knee_flexion=0.3,
        foot_clearance=0.15,
        swing_apex=0.45,
        step_width=0.18,
        torso_pitch=-0.06,
        pelvis_pitch=-0.1,
        vertical_bounce=0.05,
        lateral_sway=0.03,
        pelvis_twist=0.15,
        torso_roll=0.06,
        arm_swing=0.7,
        arm_forward=0.55,
        arm_abduction=0.45,
        elbow_flexion=1.0,
    ),
}


def canonical_behaviour(behaviour: str) -> str:
    """Map ``"jaunty_walk"``, ``"Jaunty-Walk"``, ``"jaunty walk"`` ... to the name in :data:`BEHAVIOURS`."""
    key = behaviour.lower().replace("_", "-").replace(" ", "-")
    for b in BEHAVIOURS:
        if b.lower() == key:
            return b
    raise ValueError(f"unknown behaviour {behaviour!r}; expected one of {BEHAVIOURS}")


# --------------------------------------------------------------------------------------------------
# Geometry read from the model
# --------------------------------------------------------------------------------------------------


def _body_offset(name: str) -> np.ndarray:
    return np.asarray(H.MJ_MODEL.body_pos[H.BODY_INDEX[name] + 1], np.float64)


def _body_quat(name: str) -> np.ndarray:
    return np.asarray(H.MJ_MODEL.body_quat[H.BODY_INDEX[name] + 1], np.float64)


def _geom_pos(name: str) -> np.ndarray:
    import mujoco

    return np.asarray(H.MJ_MODEL.geom_pos[mujoco.mj_name2id(H.MJ_MODEL, mujoco.mjtObj.mjOBJ_GEOM, name)], np.float64)


@dataclasses.dataclass(frozen=True)
class _Leg:
    """Two-link leg of one side, in the canonical (right-leg) frame: hip anchor at the origin, the knee
    anchor at ``(0, y0, -l1)`` in the thigh frame and the foot-sphere centre ``l2`` below the knee anchor
    along the shin's ``-z``.  Hinges: ``hip_x`` about x, ``hip_z`` about z, ``hip_y`` about y, knee
    flexion about +y (the model's knee axis is -y, so ``knee = -flexion``)."""

    side: str
    mirror: float  # +1 right, -1 left (y is reflected for the left leg)
    y0: float
    l1: float
    l2: float
    min_flexion: float  # the knee's stop (its range ends 2° short of straight)
    names: tuple[str, str, str, str]  # hip_x, hip_z, hip_y, knee

    def reach(self, flexion) -> np.ndarray:
        """Hip-anchor to foot-centre distance for a knee flexion (law of cosines, ignoring ``y0``)."""
        return np.sqrt(self.l1**2 + self.l2**2 + 2 * self.l1 * self.l2 * np.cos(flexion))


def _leg(side: str) -> _Leg:
    hx, hz, hy, kn = (H.joint(f"{side}_{n}") for n in ("hip_x", "hip_z", "hip_y", "knee"))
    mirror = 1.0 if side == "right" else -1.0
    expected = {hx.name: (mirror, 0, 0), hz.name: (0, 0, mirror), hy.name: (0, 1, 0), kn.name: (0, -1, 0)}
    for j in (hx, hz, hy, kn):
        if not np.allclose(j.axis, expected[j.name], atol=1e-6):
            raise ValueError(f"{H.HUMANOID_XML}: the leg IK expects {j.name} axis {expected[j.name]}, found {j.axis}")
    if not (np.allclose(hx.anchor, hz.anchor) and np.allclose(hx.anchor, hy.anchor) and np.allclose(hx.anchor, 0)):
        raise ValueError(
            f"{H.HUMANOID_XML}: the leg IK expects the three {side} hip hinges anchored at the thigh origin"
        )
    for b in (f"{side}_thigh", f"{side}_shin", f"{side}_foot"):
        if not np.allclose(_body_quat(b), (1, 0, 0, 0)):
            raise ValueError(f"{H.HUMANOID_XML}: the leg IK expects body {b} not rotated from its parent")
    knee = _body_offset(f"{side}_shin") + np.asarray(kn.anchor)
    foot = _body_offset(f"{side}_foot") + _geom_pos(f"{side}_foot") - np.asarray(kn.anchor)
    if abs(knee[0]) > 1e-6 or np.abs(foot[:2]).max() > 1e-6:
        raise ValueError(
            f"{H.HUMANOID_XML}: the leg IK expects the {side} knee below the hip and the foot below the knee"
        )
    return _Leg(
        side,
        mirror,
        float(mirror * knee[1]),
        float(-knee[2]),
        float(-foot[2]),
        float(-kn.upper),
        (hx.name, hz.name, hy.name, kn.name),
    )


_LEGS = {"right": _leg("right"), "left": _leg("left")}


def _leg_ik(leg: _Leg, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Angles ``(hip_x, hip_y, knee, reached)`` putting the foot centre at ``d (N, 3)`` (hip frame).

    Canonical frame (the left leg is reflected in y, which its mirrored hinge axes undo):
    ``hip_x = φ`` solves ``cos φ d_y + sin φ d_z = y0`` (the knee offset ``y0`` then lies in the plane of
    the leg); in that plane the flexion ``f`` follows from ``|e|² = l1² + l2² + 2 l1 l2 cos f`` and
    ``hip_y = θ`` rotates the bent leg ``(−l2 sin f, −l1 − l2 cos f)`` onto ``e``.  ``reached`` is False
    where the target was out of reach (the foot then falls short along the leg's direction).
    """
    d = np.asarray(d, np.float64) * np.asarray([1.0, leg.mirror, 1.0])
    rho = np.hypot(d[:, 1], d[:, 2])
    phi = np.arctan2(d[:, 2], d[:, 1]) + np.arccos(np.clip(leg.y0 / np.maximum(rho, 1e-9), -1.0, 1.0))
    c, s = np.cos(phi), np.sin(phi)
    ex, ez = d[:, 0], -s * d[:, 1] + c * d[:, 2]
    dist = np.hypot(ex, ez)
    lo, hi = abs(leg.l1 - leg.l2) + 1e-6, leg.reach(leg.min_flexion)
    reached = (dist <= hi + 1e-6) & (dist >= lo)
    cos_f = (np.clip(dist, lo, hi) ** 2 - leg.l1**2 - leg.l2**2) / (2 * leg.l1 * leg.l2)
    f = np.arccos(np.clip(cos_f, -1.0, 1.0))
    fx, fz = -leg.l2 * np.sin(f), -leg.l1 - leg.l2 * np.cos(f)
    theta = np.arctan2(fz * ex - fx * ez, fx * ex + fz * ez)
    return phi, theta, -f, reached


@dataclasses.dataclass(frozen=True)
class ArmSolver:
    """Closed-form pointing of one upper arm with the two shoulder hinges (axes ``u1``, ``u2``).

    The upper arm's rest direction ``a`` (shoulder → elbow) is ⟂ both axes in this model, so with
    ``σ = sign((u1 × u2)·a)``: ``R_u1(q1) R_u2(q2) a = σ sin q2 u1 − σ cos q2 sin q1 u2 + cos q2 cos q1 a``,
    hence ``q2 = asin(σ t·u1)``, ``q1 = atan2(−σ t·u2, t·a)`` for a target direction ``t``.
    The elbow turns the forearm in the plane of ``a`` and the forearm ``f``; its flexion from a straight
    arm is ``|angle(a → f)| + sgn · q_elbow``.
    """

    side: str
    u1: np.ndarray
    u2: np.ndarray
    a: np.ndarray
    sigma: float
    flex0: float
    elbow_sign: float
    names: tuple[str, str, str]

    def shoulder(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = t / np.linalg.norm(t, axis=-1, keepdims=True)
        q2 = np.arcsin(np.clip(self.sigma * t @ self.u1, -1, 1))
        q1 = np.arctan2(-self.sigma * t @ self.u2, t @ self.a)
        return q1, q2

    def elbow(self, flexion: np.ndarray) -> np.ndarray:
        return self.elbow_sign * (np.asarray(flexion) - self.flex0)


def _arm(side: str) -> ArmSolver:
    s1, s2, el = (H.joint(f"{side}_{n}") for n in ("shoulder1", "shoulder2", "elbow"))
    for b in (f"{side}_upper_arm", f"{side}_lower_arm"):
        if not np.allclose(_body_quat(b), (1, 0, 0, 0)):
            raise ValueError(f"{H.HUMANOID_XML}: the arm solver expects body {b} not rotated from its parent")
    u1, u2, e = (np.asarray(j.axis) for j in (s1, s2, el))
    a = _body_offset(f"{side}_lower_arm") + np.asarray(el.anchor) - np.asarray(s1.anchor)
    a = a / np.linalg.norm(a)
    f = _geom_pos(f"{side}_hand") - np.asarray(el.anchor)
    f = f / np.linalg.norm(f)
    if max(abs(u1 @ u2), abs(u1 @ a), abs(u2 @ a), abs(e @ a), abs(e @ f)) > 1e-6:
        raise ValueError(f"{H.HUMANOID_XML}: the arm solver expects orthogonal {side} shoulder axes and arm")
    signed = math.atan2(float(e @ np.cross(a, f)), float(a @ f))
    return ArmSolver(
        side,
        u1,
        u2,
        a,
        float(np.sign(np.cross(u1, u2) @ a)),
        abs(signed),
        float(np.sign(signed)),
        (s1.name, s2.name, el.name),
    )


#: Per side (``"right"``, ``"left"``), the :class:`ArmSolver` of that arm; used by the
#: procedural gaits here and by :func:`jaxprior.stride.motion.bvh.retarget` to solve the elbow.
ARMS = {"right": _arm("right"), "left": _arm("left")}


def _axis_rot(axis: str, angle: np.ndarray) -> np.ndarray:
    return rot.axis_angle_mat(np.asarray(rot.AXIS_VECTORS[axis]), np.asarray(angle, np.float64))


# --------------------------------------------------------------------------------------------------
# The generator
# --------------------------------------------------------------------------------------------------


#: Least knee bend (rad) kept by a swing leg when the root height is chosen.
_SWING_MIN_FLEXION = 0.1
#: Samples per gait cycle for the root height, and the width (in cycles) of its Gaussian smoothing.
_GRID = 256
_SMOOTHING = 0.03


def _lowpass(values: np.ndarray) -> np.ndarray:
    """Fourier coefficients of a cycle-periodic function after Gaussian smoothing.

    Convolving with a (wrapped) Gaussian of width ``_SMOOTHING`` cycles multiplies the ``k``-th
    harmonic by ``exp(-(2π k σ)² / 2)``; unlike truncating the series this does not ring.
    """
    coef = np.fft.rfft(values) / values.size
    k = np.arange(coef.size)
    return coef * np.exp(-0.5 * (2 * np.pi * k * _SMOOTHING) ** 2)


def _evaluate(coef: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The Fourier series ``coef`` (from :func:`_lowpass`) at phases ``at`` (cycles from the first sample)."""
    k = np.arange(coef.size)
    weights = np.where((k == 0) | (k == coef.size - 1), 1.0, 2.0)  # DC and Nyquist terms appear once
    waves = np.exp(2j * np.pi * np.asarray(at)[:, None] * k[None, :])
    return np.real(waves @ (coef * weights))


def _smooth_below(limit: np.ndarray, extra: np.ndarray) -> np.ndarray:
    """Fourier coefficients of ``smooth(limit) + extra`` lowered until it nowhere exceeds ``limit``.

    Smoothing rounds the corners of ``limit`` (where one foot's constraint takes over from the
    other's) and ``extra`` (the bounce) adds on top of it, so the curve is shifted down by its largest
    overshoot (8 mm for the Walk preset, 14–46 mm for the bouncier ones) and then touches ``limit`` at
    one point of the cycle.
    """
    grid = np.arange(limit.size) / limit.size
    coef = _lowpass(limit + extra)
    coef[0] += np.min(limit - _evaluate(coef, grid))
    return coef


def _bump(u: np.ndarray, apex: float) -> np.ndarray:
    """Lift profile ``u^a (1-u)^b`` on ``[0, 1]`` scaled to peak 1 at ``apex = a / (a + b)``.

    The smaller exponent is 2.2 (> 2), so height, vertical velocity and acceleration all vanish at
    lift-off and touch-down: the foot trajectory is C² across the stance/swing switch.
    """
    lo = 2.2
    a, b = (lo, lo * (1 - apex) / apex) if apex <= 0.5 else (lo * apex / (1 - apex), lo)
    u = np.clip(u, 0.0, 1.0)
    return (u**a * (1 - u) ** b) / (apex**a * (1 - apex) ** b)


def _min_jerk(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


def _leg_timing(p: GaitParams) -> dict[str, tuple[float, float]]:
    """(touch-down phase, duty factor) per leg; the right leg is the impaired one under asymmetry."""
    return {"right": (0.0, p.duty_factor * (1.0 - 0.35 * p.asymmetry)), "left": (0.5, p.duty_factor)}


def _upper_body(p: GaitParams, ph: np.ndarray):
    """Root orientation, root offsets (y sway, z bounce), abdomen and arm angles at phases ``ph``."""
    timing = _leg_timing(p)
    mid_r = timing["right"][0] + 0.5 * timing["right"][1]
    cyc = 2 * np.pi * (ph - mid_r)  # 0 at right mid-stance
    roll = p.torso_roll * np.cos(cyc) + 0.1 * p.asymmetry * (1 + np.cos(cyc)) / 2  # lean over the stance leg
    pitch = np.full_like(ph, p.torso_pitch)
    r_root = _axis_rot("y", pitch) @ _axis_rot("x", roll)
    sign = 1.0 if p.duty_factor >= 0.5 else -1.0  # walk: high at mid-stance; run: low
    bounce = sign * p.vertical_bounce * np.cos(2 * cyc)
    sway = -p.lateral_sway * np.cos(cyc)  # towards the right foot (-y) at right mid-stance
    joints = np.zeros(ph.shape + (H.NUM_JOINTS,))
    # The pelvis yaws the right hip forward at the right touch-down.
    joints[:, H.JOINT_INDEX["abdomen_z"]] = p.pelvis_twist * np.cos(2 * np.pi * ph)
    joints[:, H.JOINT_INDEX["abdomen_y"]] = -(p.torso_pitch - p.pelvis_pitch)
    joints[:, H.JOINT_INDEX["abdomen_x"]] = -roll  # keep the pelvis level
    for side, arm in ARMS.items():
        # Each arm swings forward while the opposite leg leads: right arm peaks at the left touch-down.
        lead = 0.5 if side == "right" else 0.0
        swing = p.arm_forward + p.arm_swing * np.cos(2 * np.pi * (ph - lead))
        out = -1.0 if side == "right" else 1.0
        down = np.stack(
            [
                np.zeros_like(ph),
                out * np.sin(p.arm_abduction) * np.ones_like(ph),
                -np.cos(p.arm_abduction) * np.ones_like(ph),
            ],
            -1,
        )
        target = np.einsum("nab,nb->na", _axis_rot("y", -swing), down)
        q1, q2 = arm.shoulder(target)
        joints[:, H.JOINT_INDEX[arm.names[0]]] = q1
        joints[:, H.JOINT_INDEX[arm.names[1]]] = q2
        flex = p.elbow_flexion + 0.3 * p.arm_swing * np.cos(2 * np.pi * (ph - lead))  # bend more when forward
        joints[:, H.JOINT_INDEX[arm.names[2]]] = arm.elbow(flex)
    return r_root, sway, bounce, joints


def _hip_frames(r_root: np.ndarray, joints: np.ndarray):
    """Hip anchor offsets from the root and hip frames (thigh frames at zero hip angles), per leg."""
    n = r_root.shape[0]
    qpos = np.zeros((n, H.QPOS_SIZE), np.float32)
    qpos[:, 3:7] = rot.mat_to_quat(r_root)
    qpos[:, 7:] = joints
    kin = H.tree_kinematics_host(qpos)
    out = {}
    for side in ("right", "left"):
        b = H.BODY_INDEX[f"{side}_thigh"]
        out[side] = (kin.body_pos[:, b].astype(np.float64), rot.quat_to_mat(kin.body_quat[:, b].astype(np.float64)))
    return out


def _feet(p: GaitParams, ph: np.ndarray, phase0: float, hip_mid: dict[str, np.ndarray]):
    """Foot-centre targets ``(N, 3)`` (z without the root height) and stance masks per leg."""
    timing = _leg_timing(p)
    out = {}
    for side, (touch, beta) in timing.items():
        psi = ph - touch
        k = np.floor(psi)
        s = psi - k
        stance = s < beta
        u = np.where(stance, 0.0, (s - beta) / (1.0 - beta))
        shorten = 0.12 * p.asymmetry * p.stride_length if side == "right" else 0.0  # lands short
        fall = p.stride_length * (k + touch + 0.5 * beta - phase0) + hip_mid[side][0] + p.foot_forward - shorten
        x = fall + p.stride_length * _min_jerk(u)
        clearance = p.foot_clearance * (1.0 - 0.5 * p.asymmetry if side == "right" else 1.0)
        z = H.FOOT_RADIUS + clearance * _bump(u, p.swing_apex)
        y = np.full_like(ph, (-0.5 if side == "right" else 0.5) * p.step_width)
        out[side] = (np.stack([x, y, z], -1), stance)
    return out


def generate_from_params(
    params: GaitParams, seconds: float, fps: float, *, name: str = "custom", phase: float = 0.0
) -> MotionClip:
    """Synthesise ``seconds`` of the gait ``params`` at ``fps`` frames per second, starting at ``phase``
    (in gait cycles; 0 = right foot touch-down).  See the module docstring for the construction."""
    if seconds <= 0 or fps <= 0:
        raise ValueError(f"generate({name}): seconds and fps must be positive, got seconds={seconds}, fps={fps}")
    p = params
    n = max(2, int(round(seconds * fps)) + 1)
    t = np.arange(n) / fps
    f = p.cadence / 2.0
    ph = phase + f * t
    timing = _leg_timing(p)
    grid = phase + np.arange(_GRID) / _GRID  # one cycle, densely, for the root height
    mids = np.asarray([timing[s][0] + 0.5 * timing[s][1] for s in ("right", "left")]) + np.floor(phase)
    all_ph = np.concatenate([ph, grid, mids])
    r_root, sway, bounce, joints = _upper_body(p, all_ph)
    hips = _hip_frames(r_root, joints)
    hip_mid = {s: hips[s][0][n + _GRID + i] for i, s in enumerate(("right", "left"))}
    feet = _feet(p, all_ph, phase, hip_mid)
    root_xy = np.stack([p.stride_length * (all_ph - phase), sway], -1)

    # Root height (module docstring, step 4).  ``limit[leg]`` is the highest root that leaves that foot
    # within reach: stance feet with the knee bent at least knee_flexion, swing feet with at least
    # _SWING_MIN_FLEXION (a swing foot reaching for its footfall while the hip is still behind it would
    # otherwise straighten the knee to its stop).
    g = slice(n, n + _GRID)
    limit = np.full(_GRID, np.inf)
    for side, leg in _LEGS.items():
        foot, stance = feet[side]
        hip_off = hips[side][0]
        dxy = foot[g, :2] - (root_xy[g] + hip_off[g, :2])
        reach = np.where(stance[g], leg.reach(p.knee_flexion), leg.reach(_SWING_MIN_FLEXION))
        slack = reach**2 - np.sum(dxy**2, -1)
        if np.any(slack <= 0):
            worst = int(np.argmin(slack))
            raise ValueError(
                f"generate({name}): stride_length={p.stride_length} is too long for the {side} leg at "
                f"knee_flexion={p.knee_flexion}: its foot is {np.linalg.norm(dxy[worst]):.3f} m from the hip "
                f"horizontally, beyond the reach {reach[worst]:.3f} m; shorten the stride or lower the duty "
                "factor or the knee flexion"
            )
        limit = np.minimum(limit, foot[g, 2] + np.sqrt(slack) - hip_off[g, 2])
    coef = _smooth_below(limit, bounce[g])
    root_z = _evaluate(coef, all_ph[:n] - phase)
    root = np.concatenate([root_xy[:n], root_z[:, None]], -1)

    # Legs by inverse kinematics in each hip frame.
    joints = joints[:n].copy()
    for side, leg in _LEGS.items():
        foot = feet[side][0][:n]
        hip_pos, hip_rot = hips[side][0][:n] + root, hips[side][1][:n]
        d = np.einsum("nba,nb->na", hip_rot, foot - hip_pos)  # world -> hip frame
        hx, hy, kn, _ = _leg_ik(leg, d)
        joints[:, H.JOINT_INDEX[leg.names[0]]] = hx
        joints[:, H.JOINT_INDEX[leg.names[2]]] = hy
        joints[:, H.JOINT_INDEX[leg.names[3]]] = kn
    joints = np.clip(joints, H.JOINT_LOWER, H.JOINT_UPPER)
    quat = rot.mat_to_quat(r_root[:n])
    return make_clip(root, quat, joints, fps, name)


def generate(
    behaviour: str, seconds: float, fps: float, *, seed: int | None = None, variation: float = 0.0
) -> MotionClip:
    """A reference clip of one of the :data:`BEHAVIOURS`.

    Args:
      behaviour: behaviour name (case, ``_`` and spaces are forgiven: ``"crouch_walk"`` works).
      seconds: clip length; ``round(seconds * fps) + 1`` frames.
      fps: frame rate, e.g. 30 (mocap) or :data:`jaxprior.envs.humanoid.CONTROL_FPS` (66.7, the env).
      seed: with a seed the clip starts at a random phase of the cycle; ``None`` starts at the right
        foot's touch-down.
      variation: relative jitter of the gait parameters (each non-zero one is scaled by
        ``1 + variation · N(0, 1)`` and clipped to its documented range), for a family of slightly
        different clips per style; needs a ``seed``.  A large jitter can make a stride unreachable,
        which raises the ``ValueError`` of :func:`generate_from_params`.
    """
    name = canonical_behaviour(behaviour)
    params = PRESETS[name]
    if variation < 0:
        raise ValueError(f"generate({name}): variation must be >= 0, got {variation}")
    phase = 0.0
    if seed is not None:
        rng = np.random.default_rng(seed)
        phase = float(rng.uniform())
        if variation > 0:
            changes = {}
            for fld in dataclasses.fields(GaitParams):
                value = getattr(params, fld.name)
                if value == 0.0:
                    continue
                meta = fld.metadata["jaxprior"]
                new = value * (1.0 + variation * rng.standard_normal())
                changes[fld.name] = float(np.clip(new, meta["low"], meta["high"]))
            params = dataclasses.replace(params, **changes)
    elif variation > 0:
        raise ValueError(f"generate({name}): variation needs a seed")
    return generate_from_params(params, seconds, fps, name=name, phase=phase)


def library(seconds: float, fps: float) -> dict[str, MotionClip]:
    """One clip per behaviour (presets, starting at the right touch-down), keyed by behaviour name."""
    return {b: generate(b, seconds, fps) for b in BEHAVIOURS}


# --------------------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------------------

_SEGMENTS = (
    ("ee:head", "torso"),
    ("torso", "lwaist"),
    ("lwaist", "pelvis"),
    ("pelvis", "right_thigh"),
    ("right_thigh", "right_shin"),
    ("right_shin", "ee:right_foot"),
    ("pelvis", "left_thigh"),
    ("left_thigh", "left_shin"),
    ("left_shin", "ee:left_foot"),
    ("torso", "right_upper_arm"),
    ("right_upper_arm", "right_lower_arm"),
    ("right_lower_arm", "ee:right_hand"),
    ("torso", "left_upper_arm"),
    ("left_upper_arm", "left_lower_arm"),
    ("left_lower_arm", "ee:left_hand"),
)


def _point(kin, name: str) -> np.ndarray:
    if name.startswith("ee:"):
        return kin.ee_pos[:, H.END_EFFECTORS.index(name[3:])]
    return kin.body_pos[:, H.BODY_INDEX[name]]


def plot_clip(clip: MotionClip, path: str | Path, *, frames: int = 8) -> Path:
    """Write one PNG: joint-angle curves (degrees) and a side-view stick-figure filmstrip of ``clip``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    kin = H.tree_kinematics_host(np.asarray(clip.qpos()))
    t = np.arange(clip.num_frames) / clip.fps
    deg = np.degrees(np.asarray(clip.joint_pos))
    groups = {
        "trunk": [n for n in H.JOINT_NAMES if n.startswith("abdomen")],
        "right leg": [n for n in H.JOINT_NAMES if n.startswith("right_") and ("hip" in n or "knee" in n)],
        "left leg": [n for n in H.JOINT_NAMES if n.startswith("left_") and ("hip" in n or "knee" in n)],
        "arms": [n for n in H.JOINT_NAMES if "shoulder" in n or "elbow" in n],
    }
    fig = plt.figure(figsize=(14, 8))
    grid = fig.add_gridspec(2, 4, height_ratios=[1.0, 1.1])
    for i, (title, names) in enumerate(groups.items()):
        ax = fig.add_subplot(grid[0, i])
        for nm in names:
            ax.plot(t, deg[:, H.JOINT_INDEX[nm]], label=nm, lw=1.2)
        ax.set_title(title)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("angle (deg)")
        ax.legend(fontsize=6, loc="upper right")
    ax = fig.add_subplot(grid[1, :])
    picks = np.linspace(0, clip.num_frames - 1, frames).round().astype(int)
    spacing = 0.9
    for k, i in enumerate(picks):
        shift = k * spacing - kin.body_pos[i, 0, 0]  # each frame centred on its own slot of the strip
        for a, b in _SEGMENTS:
            pa, pb = _point(kin, a)[i], _point(kin, b)[i]
            colour = "tab:red" if "right" in a + b else "tab:blue" if "left" in a + b else "0.25"
            ax.plot([pa[0] + shift, pb[0] + shift], [pa[2], pb[2]], color=colour, lw=2)
        head = kin.ee_pos[i, H.END_EFFECTORS.index("head")]
        ax.add_patch(plt.Circle((head[0] + shift, head[2]), 0.09, fill=False, color="0.25"))
        ax.text(k * spacing, -0.12, f"{picks[k] / clip.fps:.2f} s", ha="center", fontsize=8)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlim(-0.6, (frames - 1) * spacing + 0.6)
    ax.set_ylim(-0.2, 1.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x relative to the root (m), frames side by side")
    ax.set_ylabel("z (m)")
    ax.set_title(f"{clip.name}: side view, {frames} frames over {clip.duration:.2f} s (red = right, blue = left)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def plot_behaviours(out_dir: str | Path, *, seconds: float | None = None, fps: float = 30.0) -> dict[str, Path]:
    """Write ``<out_dir>/<behaviour>.png`` for every behaviour (one gait cycle unless ``seconds``)."""
    out_dir = Path(out_dir)
    paths = {}
    for b in BEHAVIOURS:
        clip = generate(b, seconds if seconds is not None else PRESETS[b].period, fps)
        paths[b] = plot_clip(clip, out_dir / f"{b}.png")
    return paths


def clip_summary(clip: MotionClip) -> Mapping[str, float]:
    """A few measurable numbers of a clip: mean root height and speed, and its joint-angle spread."""
    pos = np.asarray(clip.root_pos)
    return {
        "root_height": float(pos[:, 2].mean()),
        "speed": float(np.linalg.norm(pos[-1, :2] - pos[0, :2]) / max(clip.duration, 1e-9)),
        "joint_range": float(np.ptp(np.asarray(clip.joint_pos), axis=0).mean()),
    }
