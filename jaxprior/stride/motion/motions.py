"""Procedural reference motions for the eight STRIDE behaviours (thesis ch. 4, §4.5.1).

The thesis trains eight locomotion styles — {Run, Jaunty-Walk, Stomp-Walk, Crouch-Walk, Limp-Walk,
Stoop-Walk, Joyful-Walk, Walk} — against style discriminators fed with 1–3 s clips retargeted from the
LAFAN1 mocap set (Harvey et al. 2020).  LAFAN1 cannot be downloaded here, so this module *synthesises*
kinematic reference clips for the Brax humanoid (:mod:`jaxprior.envs.humanoid`) from a small set of
interpretable gait parameters (:class:`~jaxprior.stride.motion.gaits.GaitParams`, one preset per behaviour in :data:`~jaxprior.stride.motion.gaits.GAITS`).
Real mocap can replace them through :func:`jaxprior.stride.motion.retarget.retarget`, which yields the same
:class:`~jaxprior.stride.motion.clip.MotionClip`.  This is a deviation from the thesis' data, named here and in the report.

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
   differences (:func:`~jaxprior.stride.motion.clip.make_clip`).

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
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from jaxprior.envs import humanoid
from jaxprior.envs import rotations as rot
from jaxprior.stride.motion.clip import MotionClip, make_clip
from jaxprior.stride.motion.gaits import BEHAVIOURS, GAITS, GaitParams, canonical_behaviour


# --------------------------------------------------------------------------------------------------
# Geometry read from the model
# --------------------------------------------------------------------------------------------------


def _body_offset(name: str) -> np.ndarray:
    return np.asarray(humanoid.MJ_MODEL.body_pos[humanoid.BODY_INDEX[name] + 1], np.float64)


def _body_quat(name: str) -> np.ndarray:
    return np.asarray(humanoid.MJ_MODEL.body_quat[humanoid.BODY_INDEX[name] + 1], np.float64)


def _geom_pos(name: str) -> np.ndarray:
    import mujoco

    return np.asarray(humanoid.MJ_MODEL.geom_pos[mujoco.mj_name2id(humanoid.MJ_MODEL, mujoco.mjtObj.mjOBJ_GEOM, name)], np.float64)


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
    hx, hz, hy, kn = (humanoid.joint(f"{side}_{n}") for n in ("hip_x", "hip_z", "hip_y", "knee"))
    mirror = 1.0 if side == "right" else -1.0
    expected = {hx.name: (mirror, 0, 0), hz.name: (0, 0, mirror), hy.name: (0, 1, 0), kn.name: (0, -1, 0)}
    for j in (hx, hz, hy, kn):
        if not np.allclose(j.axis, expected[j.name], atol=1e-6):
            raise ValueError(f"{humanoid.HUMANOID_XML}: the leg IK expects {j.name} axis {expected[j.name]}, found {j.axis}")
    if not (np.allclose(hx.anchor, hz.anchor) and np.allclose(hx.anchor, hy.anchor) and np.allclose(hx.anchor, 0)):
        raise ValueError(
            f"{humanoid.HUMANOID_XML}: the leg IK expects the three {side} hip hinges anchored at the thigh origin"
        )
    for b in (f"{side}_thigh", f"{side}_shin", f"{side}_foot"):
        if not np.allclose(_body_quat(b), (1, 0, 0, 0)):
            raise ValueError(f"{humanoid.HUMANOID_XML}: the leg IK expects body {b} not rotated from its parent")
    knee = _body_offset(f"{side}_shin") + np.asarray(kn.anchor)
    foot = _body_offset(f"{side}_foot") + _geom_pos(f"{side}_foot") - np.asarray(kn.anchor)
    if abs(knee[0]) > 1e-6 or np.abs(foot[:2]).max() > 1e-6:
        raise ValueError(
            f"{humanoid.HUMANOID_XML}: the leg IK expects the {side} knee below the hip and the foot below the knee"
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
    s1, s2, el = (humanoid.joint(f"{side}_{n}") for n in ("shoulder1", "shoulder2", "elbow"))
    for b in (f"{side}_upper_arm", f"{side}_lower_arm"):
        if not np.allclose(_body_quat(b), (1, 0, 0, 0)):
            raise ValueError(f"{humanoid.HUMANOID_XML}: the arm solver expects body {b} not rotated from its parent")
    u1, u2, e = (np.asarray(j.axis) for j in (s1, s2, el))
    a = _body_offset(f"{side}_lower_arm") + np.asarray(el.anchor) - np.asarray(s1.anchor)
    a = a / np.linalg.norm(a)
    f = _geom_pos(f"{side}_hand") - np.asarray(el.anchor)
    f = f / np.linalg.norm(f)
    if max(abs(u1 @ u2), abs(u1 @ a), abs(u2 @ a), abs(e @ a), abs(e @ f)) > 1e-6:
        raise ValueError(f"{humanoid.HUMANOID_XML}: the arm solver expects orthogonal {side} shoulder axes and arm")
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
#: procedural gaits here and by :func:`jaxprior.stride.motion.retarget.retarget` to solve the elbow.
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
    joints = np.zeros(ph.shape + (humanoid.NUM_JOINTS,))
    # The pelvis yaws the right hip forward at the right touch-down.
    joints[:, humanoid.JOINT_INDEX["abdomen_z"]] = p.pelvis_twist * np.cos(2 * np.pi * ph)
    joints[:, humanoid.JOINT_INDEX["abdomen_y"]] = -(p.torso_pitch - p.pelvis_pitch)
    joints[:, humanoid.JOINT_INDEX["abdomen_x"]] = -roll  # keep the pelvis level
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
        joints[:, humanoid.JOINT_INDEX[arm.names[0]]] = q1
        joints[:, humanoid.JOINT_INDEX[arm.names[1]]] = q2
        flex = p.elbow_flexion + 0.3 * p.arm_swing * np.cos(2 * np.pi * (ph - lead))  # bend more when forward
        joints[:, humanoid.JOINT_INDEX[arm.names[2]]] = arm.elbow(flex)
    return r_root, sway, bounce, joints


def _hip_frames(r_root: np.ndarray, joints: np.ndarray):
    """Hip anchor offsets from the root and hip frames (thigh frames at zero hip angles), per leg."""
    n = r_root.shape[0]
    qpos = np.zeros((n, humanoid.QPOS_SIZE), np.float32)
    qpos[:, 3:7] = rot.mat_to_quat(r_root)
    qpos[:, 7:] = joints
    kin = humanoid.tree_kinematics_host(qpos)
    out = {}
    for side in ("right", "left"):
        b = humanoid.BODY_INDEX[f"{side}_thigh"]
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
        z = humanoid.FOOT_RADIUS + clearance * _bump(u, p.swing_apex)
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
        joints[:, humanoid.JOINT_INDEX[leg.names[0]]] = hx
        joints[:, humanoid.JOINT_INDEX[leg.names[2]]] = hy
        joints[:, humanoid.JOINT_INDEX[leg.names[3]]] = kn
    joints = np.clip(joints, humanoid.JOINT_LOWER, humanoid.JOINT_UPPER)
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
    params = GAITS[name]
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
        return kin.ee_pos[:, humanoid.END_EFFECTORS.index(name[3:])]
    return kin.body_pos[:, humanoid.BODY_INDEX[name]]


def plot_clip(clip: MotionClip, path: str | Path, *, frames: int = 8) -> Path:
    """Write one PNG: joint-angle curves (degrees) and a side-view stick-figure filmstrip of ``clip``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    kin = humanoid.tree_kinematics_host(np.asarray(clip.qpos()))
    t = np.arange(clip.num_frames) / clip.fps
    deg = np.degrees(np.asarray(clip.joint_pos))
    groups = {
        "trunk": [n for n in humanoid.JOINT_NAMES if n.startswith("abdomen")],
        "right leg": [n for n in humanoid.JOINT_NAMES if n.startswith("right_") and ("hip" in n or "knee" in n)],
        "left leg": [n for n in humanoid.JOINT_NAMES if n.startswith("left_") and ("hip" in n or "knee" in n)],
        "arms": [n for n in humanoid.JOINT_NAMES if "shoulder" in n or "elbow" in n],
    }
    fig = plt.figure(figsize=(14, 8))
    grid = fig.add_gridspec(2, 4, height_ratios=[1.0, 1.1])
    for i, (title, names) in enumerate(groups.items()):
        ax = fig.add_subplot(grid[0, i])
        for nm in names:
            ax.plot(t, deg[:, humanoid.JOINT_INDEX[nm]], label=nm, lw=1.2)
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
        head = kin.ee_pos[i, humanoid.END_EFFECTORS.index("head")]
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
        clip = generate(b, seconds if seconds is not None else GAITS[b].period, fps)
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
