"""Retargeting BVH motion onto the 17-hinge Brax humanoid (:mod:`jaxprior.envs.humanoid`), so that a downloaded
LAFAN1 ``.bvh`` (read by :mod:`jaxprior.stride.motion.bvh`) becomes a
:class:`~jaxprior.stride.motion.clip.MotionClip` just like the procedural clips (thesis §4.5.1).

**Retargeting** (:func:`retarget`), per frame:

1. BVH forward kinematics gives every joint's position; they are turned into the humanoid's world
   (Y-up → Z-up by ``(x, y, z) → (z, x, y)``, i.e. BVH ``+z`` becomes forward ``+x``; centimetres →
   metres) and scaled by the ratio of the humanoid's leg length (hip → knee → ankle) to the BVH actor's.
2. Body frames are built from joint *positions*, not from the BVH joint rotations, so the retargeter
   does not depend on how a file orients its joint axes (LAFAN1's point along the bones):
   pelvis from the hip line and ``Hips → Spine``; torso from the shoulder line and ``Spine1 → Neck``;
   each shin from ``Leg → Foot`` and ``Foot → Toe``; each thigh from ``UpLeg → Leg`` with the knee axis of
   its shin.  Each frame is matched to the same two directions measured on the humanoid's own
   landmarks (:data:`LANDMARKS`), which calibrates the rest pose.
3. Local rotations are projected onto the hinges (the "documented decomposition"):
   abdomen ``R_torsoᵀ R_pelvis = Q R_z R_y Q' R_x`` and hips ``R_pelvisᵀ R_thigh = R_x R_z R_y`` are
   solved exactly (closed-form Tait–Bryan angles, refined by Gauss–Newton on the SO(3) log residual
   for the model's small fixed body rotations); knees take the twist of ``R_thighᵀ R_shin`` about the
   knee axis (swing–twist split); each upper arm is pointed along ``Arm → ForeArm`` with the two
   shoulder hinges in closed form (its twist about the arm, which two hinges cannot express, is
   dropped); elbows take the angle between upper arm and forearm.
4. The root (torso) orientation is the torso frame; its position puts the humanoid's hip centre on
   the scaled trajectory of the BVH hip centre (midpoint of the two ``UpLeg`` joints, which the
   ``Hips`` root carries), then the clip is lowered/raised so the feet touch the ground (10th
   percentile of the lower foot's height = foot radius).  Angles are clipped to the MJCF ranges.

:func:`clip_to_bvh` goes the other way (a humanoid clip on a LAFAN1-named 22-joint skeleton with the
humanoid's proportions), which is what the round-trip test and users without mocap need.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from jaxprior.envs import humanoid
from jaxprior.envs import rotations as rot
from jaxprior.stride.motion import motions
from jaxprior.stride.motion.bvh import BVHJoint, BVHMotion, bvh_forward_kinematics, parse_bvh
from jaxprior.stride.motion.clip import MotionClip, make_clip, resample_clip

# --------------------------------------------------------------------------------------------------
# The LAFAN1-like skeleton on the humanoid
# --------------------------------------------------------------------------------------------------

#: BVH joint of every role the retargeter reads; the defaults are LAFAN1's 22 joint names.
LAFAN1_JOINT_MAP: dict[str, str] = {
    "hips": "Hips",
    "left_up_leg": "LeftUpLeg",
    "left_leg": "LeftLeg",
    "left_foot": "LeftFoot",
    "left_toe": "LeftToe",
    "right_up_leg": "RightUpLeg",
    "right_leg": "RightLeg",
    "right_foot": "RightFoot",
    "right_toe": "RightToe",
    "spine": "Spine",
    "spine1": "Spine1",
    "spine2": "Spine2",
    "neck": "Neck",
    "head": "Head",
    "left_shoulder": "LeftShoulder",
    "left_arm": "LeftArm",
    "left_fore_arm": "LeftForeArm",
    "left_hand": "LeftHand",
    "right_shoulder": "RightShoulder",
    "right_arm": "RightArm",
    "right_fore_arm": "RightForeArm",
    "right_hand": "RightHand",
}

#: Parent role of each role in the LAFAN1 hierarchy (``None`` for the root).
LAFAN1_PARENTS: dict[str, str | None] = {
    "hips": None,
    "left_up_leg": "hips",
    "left_leg": "left_up_leg",
    "left_foot": "left_leg",
    "left_toe": "left_foot",
    "right_up_leg": "hips",
    "right_leg": "right_up_leg",
    "right_foot": "right_leg",
    "right_toe": "right_foot",
    "spine": "hips",
    "spine1": "spine",
    "spine2": "spine1",
    "neck": "spine2",
    "head": "neck",
    "left_shoulder": "spine2",
    "left_arm": "left_shoulder",
    "left_fore_arm": "left_arm",
    "left_hand": "left_fore_arm",
    "right_shoulder": "spine2",
    "right_arm": "right_shoulder",
    "right_fore_arm": "right_arm",
    "right_hand": "right_fore_arm",
}


def _joint_anchor(name: str) -> np.ndarray:
    return np.asarray(humanoid.joint(name).anchor, np.float64)


def _body_pos(name: str) -> np.ndarray:
    return np.asarray(humanoid.MJ_MODEL.body_pos[humanoid.body_index(name) + 1], np.float64)


def _landmarks() -> dict[str, tuple[str, np.ndarray]]:
    """Humanoid point of each role: ``(body it rides, position in that body's frame)``.

    A role's point is fixed both in its own body and in its parent role's body (a hinge anchor between
    the two, or a point of a shared body), so a BVH skeleton placed on these points reproduces the
    humanoid exactly.  All are model-derived (hinge anchors, body origins, geom centres) except the
    points the humanoid lacks: toes (10 cm ahead of and 5 cm below the foot-sphere centre), Spine2
    (halfway between the abdomen anchor and the torso origin), neck and clavicles.
    """
    lm: dict[str, tuple[str, np.ndarray]] = {}
    hip_centre = 0.5 * (_body_pos("right_thigh") + _body_pos("left_thigh"))
    lm["hips"] = ("pelvis", hip_centre)
    for side in ("left", "right"):
        knee = _joint_anchor(f"{side}_knee")
        foot = _body_pos(f"{side}_foot") + np.asarray(
            humanoid.MJ_MODEL.geom_pos[humanoid.END_EFFECTOR_GEOM_IDS[humanoid.END_EFFECTORS.index(f"{side}_foot")]], np.float64
        )
        lm[f"{side}_up_leg"] = (f"{side}_thigh", _joint_anchor(f"{side}_hip_x"))
        lm[f"{side}_leg"] = (f"{side}_shin", knee)
        lm[f"{side}_foot"] = (f"{side}_shin", foot)
        lm[f"{side}_toe"] = (f"{side}_shin", foot + np.asarray([0.10, 0.0, -0.05]))
        lm[f"{side}_arm"] = (f"{side}_upper_arm", _joint_anchor(f"{side}_shoulder1"))
        lm[f"{side}_fore_arm"] = (f"{side}_lower_arm", _joint_anchor(f"{side}_elbow"))
        hand = np.asarray(
            humanoid.MJ_MODEL.geom_pos[humanoid.END_EFFECTOR_GEOM_IDS[humanoid.END_EFFECTORS.index(f"{side}_hand")]], np.float64
        )
        lm[f"{side}_hand"] = (f"{side}_lower_arm", hand)
        shoulder = _body_pos(f"{side}_upper_arm")
        lm[f"{side}_shoulder"] = ("torso", np.asarray([0.0, 0.45 * shoulder[1], shoulder[2]]))
    # The abdomen anchors, expressed in the frames of the bodies that carry them.
    lw_quat = humanoid.MJ_MODEL.body_quat[humanoid.body_index("lwaist") + 1]
    pel_quat = humanoid.MJ_MODEL.body_quat[humanoid.body_index("pelvis") + 1]
    pel_in_lw = _body_pos("pelvis") + rot.quat_rotate(np.asarray(pel_quat, np.float64), _joint_anchor("abdomen_x"))
    lm["spine"] = ("lwaist", pel_in_lw)
    lw_in_torso = _body_pos("lwaist") + rot.quat_rotate(np.asarray(lw_quat, np.float64), _joint_anchor("abdomen_z"))
    lm["spine1"] = ("torso", lw_in_torso)
    head = np.asarray(humanoid.MJ_MODEL.geom_pos[humanoid.END_EFFECTOR_GEOM_IDS[humanoid.END_EFFECTORS.index("head")]], np.float64)
    lm["spine2"] = ("torso", np.asarray([lw_in_torso[0] / 2, 0.0, 0.5 * lw_in_torso[2]]))
    lm["neck"] = ("torso", np.asarray([0.0, 0.0, 0.5 * head[2]]))
    lm["head"] = ("torso", head)
    return lm


#: Humanoid landmark of each role: ``(body, point in the body frame)`` — see :func:`_landmarks`.
LANDMARKS: dict[str, tuple[str, np.ndarray]] = _landmarks()

#: End sites written after the leaf roles (in the leaf's body frame, metres).
_END_SITES = {
    "head": np.asarray([0.0, 0.0, 0.09]),
    "left_toe": np.asarray([0.05, 0.0, 0.0]),
    "right_toe": np.asarray([0.05, 0.0, 0.0]),
    "left_hand": np.asarray([0.04, -0.04, 0.04]),
    "right_hand": np.asarray([0.04, 0.04, 0.04]),
}

_ZUP_TO_YUP = np.asarray([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # (x, y, z) -> (y, z, x)


def _axes(up_axis: str) -> np.ndarray:
    """Matrix mapping humanoid (Z-up) world coordinates to file coordinates."""
    if up_axis == "y":
        return _ZUP_TO_YUP
    if up_axis == "z":
        return np.eye(3)
    raise ValueError(f"up_axis must be 'y' or 'z', got {up_axis!r}")


def _landmark_world(kin: humanoid.Kinematics, role: str) -> np.ndarray:
    body, local = LANDMARKS[role]
    b = humanoid.body_index(body)
    return kin.body_pos[:, b] + rot.quat_rotate(kin.body_quat[:, b], local)


@functools.lru_cache(maxsize=1)
def _zero_pose_kinematics() -> humanoid.Kinematics:
    q = np.zeros((1, humanoid.QPOS_SIZE), np.float32)
    q[0, 3] = 1.0
    kin = humanoid.tree_kinematics_host(q)
    return humanoid.Kinematics(
        *(
            np.asarray(a, np.float64)
            for a in (kin.body_pos, kin.body_quat, kin.body_lin_vel, kin.body_ang_vel, kin.ee_pos)
        )
    )


def clip_to_bvh(
    clip: MotionClip,
    *,
    units_per_metre: float = 100.0,
    scale: float = 1.0,
    rotation_order: str = "ZYX",
    up_axis: str = "y",
    rest_rotations: Mapping[str, np.ndarray] | None = None,
    joint_map: Mapping[str, str] = LAFAN1_JOINT_MAP,
) -> BVHMotion:
    """A humanoid clip as a BVH motion on a LAFAN1-named 22-joint skeleton.

    Joints sit on :data:`LANDMARKS` (the humanoid's proportions times ``scale``; ``units_per_metre=100``
    writes centimetres like LAFAN1), axes are converted to ``up_axis``, the root has 6 channels
    (position, then rotation) and the others 3 rotation channels in ``rotation_order``.  Each joint's
    frame is its humanoid body's frame, or that frame turned by ``rest_rotations[role]`` (a 3×3 matrix,
    body → joint frame) to mimic files whose joint axes point elsewhere (LAFAN1's run along the bones).
    """
    if sorted(rotation_order.lower()) != ["x", "y", "z"]:
        raise ValueError(f"clip_to_bvh: rotation_order must be a permutation of XYZ, got {rotation_order!r}")
    a = _axes(up_axis)
    unit = units_per_metre * scale
    roles = list(LAFAN1_PARENTS)
    rest = {r: np.eye(3) for r in roles}
    for r, m in (rest_rotations or {}).items():
        if r not in rest:
            raise KeyError(f"clip_to_bvh: unknown role {r!r} in rest_rotations; expected one of {roles}")
        rest[r] = np.asarray(m, np.float64)
    kin = humanoid.tree_kinematics_host(np.asarray(clip.qpos()))
    body_mats = np.asarray(rot.quat_to_mat(np.asarray(kin.body_quat, np.float64)))  # (T, 13, 3, 3)
    # Global joint frames in file axes: G = A R_body Aᵀ C.
    glob = {r: a @ body_mats[:, humanoid.body_index(LANDMARKS[r][0])] @ a.T @ rest[r] for r in roles}
    joints, columns = [], []
    order = rotation_order.upper()
    for r in roles:
        parent = LAFAN1_PARENTS[r]
        if parent is None:
            offset = np.zeros(3)
            channels = ("Xposition", "Yposition", "Zposition") + tuple(f"{c}rotation" for c in order)
            root = np.asarray(_landmark_world(kin, r), np.float64) @ a.T * unit
            local = glob[r]
            columns.append(root)
        else:
            # Parent joint -> this joint in the parent's body frame, from the zero pose (both points
            # are fixed in that body).
            rel = _body_vector(parent, r, LANDMARKS[parent][0])
            offset = rest[parent].T @ (a @ rel) * unit
            channels = tuple(f"{c}rotation" for c in order)
            local = np.swapaxes(glob[parent], -1, -2) @ glob[r]
        columns.append(np.degrees(rot.mat_to_euler(local, order.lower())))
        sites = ()
        if r in _END_SITES:
            sites = (rest[r].T @ (a @ _END_SITES[r]) * unit,)
        joints.append(BVHJoint(joint_map[r], roles.index(parent) if parent else -1, offset, channels, sites))
    frames = np.concatenate(columns, axis=1)
    return BVHMotion(tuple(joints), frames, 1.0 / clip.fps, f"<{clip.name}>")


# --------------------------------------------------------------------------------------------------
# Retargeting
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RetargetConfig:
    """How :func:`retarget` reads a BVH file.

    Attributes:
      joint_map: BVH joint name for every role of :data:`LAFAN1_JOINT_MAP` (only the roles the
        retargeter reads are required: hips, spine, spine1, neck, the up-legs, legs, feet, toes, arms,
        fore-arms and hands).
      up_axis: ``"y"`` (LAFAN1, most mocap) or ``"z"``.
      units_per_metre: file units per metre (100 for centimetres).
      scale_to_humanoid: scale positions by humanoid leg length / actor leg length.
      ground: shift the clip vertically so that its feet touch the ground.
      fps: resample the clip to this rate (e.g. the env's control rate); ``None`` keeps the file's.
    """

    joint_map: Mapping[str, str] = dataclasses.field(default_factory=lambda: dict(LAFAN1_JOINT_MAP))
    up_axis: str = "y"
    units_per_metre: float = 100.0
    scale_to_humanoid: bool = True
    ground: bool = True
    fps: float | None = None


_REQUIRED_ROLES = (
    "hips",
    "spine",
    "spine1",
    "neck",
    "left_up_leg",
    "left_leg",
    "left_foot",
    "left_toe",
    "right_up_leg",
    "right_leg",
    "right_foot",
    "right_toe",
    "left_arm",
    "left_fore_arm",
    "left_hand",
    "right_arm",
    "right_fore_arm",
    "right_hand",
)


@functools.lru_cache(maxsize=None)
def _body_vector(role_from: str, role_to: str, body: str) -> np.ndarray:
    """``point(role_to) - point(role_from)`` in the frame of ``body`` (humanoid zero pose)."""
    zero = _zero_pose_kinematics()
    b = humanoid.body_index(body)
    r0 = np.asarray(rot.quat_to_mat(zero.body_quat[0, b]))
    return r0.T @ (_landmark_world(zero, role_to)[0] - _landmark_world(zero, role_from)[0])


def _hinge_chain(chain: Sequence) -> Callable[[np.ndarray], np.ndarray]:
    """``R(q)`` for a chain of fixed rotations (3×3 arrays) and hinge axes (3-tuples), ``q (N, k)``."""

    def build(q):
        out = np.broadcast_to(np.eye(3), q.shape[:-1] + (3, 3))
        k = 0
        for item in chain:
            if isinstance(item, np.ndarray) and item.shape == (3, 3):
                out = out @ item
            else:
                out = out @ rot.axis_angle_mat(np.asarray(item, np.float64), q[..., k])
                k += 1
        return out

    return build


def _solve_hinges(target: np.ndarray, chain: Sequence, iterations: int = 6) -> np.ndarray:
    """Angles ``q (N, 3)`` with ``R(q) ≈ target (N, 3, 3)`` for a chain of three hinges and fixed rotations.

    Initialised in closed form as Tait–Bryan angles (hinge axes must be signed coordinate axes; the
    fixed rotations are ignored for it), then refined by Gauss–Newton on ``log(R(q)ᵀ target)`` with a
    finite-difference Jacobian, which absorbs the fixed rotations.
    """
    axes = [np.asarray(c, np.float64) for c in chain if not (isinstance(c, np.ndarray) and c.shape == (3, 3))]
    idx = [int(np.argmax(np.abs(ax))) for ax in axes]
    sign = np.asarray([np.sign(ax[i]) for ax, i in zip(axes, idx, strict=True)])
    order = "".join("xyz"[i] for i in idx)
    q = rot.mat_to_euler(target, order) * sign
    build = _hinge_chain(chain)
    eps = 1e-6
    for _ in range(iterations):
        base = build(q)
        res = rot.quat_log(rot.mat_to_quat(np.swapaxes(base, -1, -2) @ target))
        jac = np.zeros(q.shape[:-1] + (3, 3))
        for k in range(3):
            dq = np.zeros(3)
            dq[k] = eps
            moved = rot.quat_log(rot.mat_to_quat(np.swapaxes(build(q + dq), -1, -2) @ target))
            jac[..., :, k] = (moved - res) / eps
        step = np.linalg.solve(jac + 1e-9 * np.eye(3), -res[..., None])[..., 0]
        q = q + step
    return q


def _zup(motion: BVHMotion, config: RetargetConfig) -> dict[str, np.ndarray]:
    """Joint positions of the mapped roles in humanoid axes and metres ``{role: (F, 3)}``."""
    missing = [r for r in _REQUIRED_ROLES if r not in config.joint_map]
    if missing:
        raise KeyError(f"retarget: joint_map lacks roles {missing}")
    pos, _ = bvh_forward_kinematics(motion)
    a = _axes(config.up_axis)
    out = {}
    for role in _REQUIRED_ROLES:
        name = config.joint_map[role]
        try:
            i = motion.index(name)
        except KeyError:
            raise KeyError(
                f"{motion.source}: retarget needs joint {name!r} for role {role!r}; the file has {motion.names}"
            ) from None
        out[role] = pos[:, i] @ a / config.units_per_metre  # file -> humanoid axes (a is orthogonal)
    return out


def humanoid_leg_length() -> float:
    """Hip anchor → knee anchor → foot-sphere centre of the humanoid (m)."""
    return float(
        np.mean(
            [
                np.linalg.norm(_body_vector(f"{s}_up_leg", f"{s}_leg", f"{s}_thigh"))
                + np.linalg.norm(_body_vector(f"{s}_leg", f"{s}_foot", f"{s}_shin"))
                for s in ("left", "right")
            ]
        )
    )


def retarget(motion: BVHMotion, config: RetargetConfig | None = None, *, name: str | None = None) -> MotionClip:
    """Retarget a BVH motion onto the humanoid (module docstring, steps 1–4) → :class:`MotionClip`."""
    config = config or RetargetConfig()
    p = _zup(motion, config)
    if config.scale_to_humanoid:
        actor = np.mean(
            [
                np.linalg.norm(p[f"{s}_leg"] - p[f"{s}_up_leg"], axis=-1)
                + np.linalg.norm(p[f"{s}_foot"] - p[f"{s}_leg"], axis=-1)
                for s in ("left", "right")
            ]
        )
        if actor <= 1e-6:
            raise ValueError(f"{motion.source}: the actor's legs have zero length; check joint_map and units")
        ratio = humanoid_leg_length() / actor
        p = {k: v * ratio for k, v in p.items()}
    f = motion.num_frames

    def frame(primary, hint, body_primary, body_hint):
        return rot.frame_from_vectors(primary, hint, body_primary, body_hint)

    r_pel = frame(
        p["left_up_leg"] - p["right_up_leg"],
        p["spine"] - p["hips"],
        _body_vector("right_up_leg", "left_up_leg", "pelvis"),
        _body_vector("hips", "spine", "pelvis"),
    )
    r_tor = frame(
        p["left_arm"] - p["right_arm"],
        p["neck"] - p["spine1"],
        _body_vector("right_arm", "left_arm", "torso"),
        _body_vector("spine1", "neck", "torso"),
    )
    joints = np.zeros((f, humanoid.NUM_JOINTS))

    # Abdomen: torso -> lwaist (fixed rotation, abdomen_z, abdomen_y) -> pelvis (fixed rotation, abdomen_x).
    q_lw = rot.quat_to_mat(np.asarray(humanoid.MJ_MODEL.body_quat[humanoid.body_index("lwaist") + 1], np.float64))
    q_pel = rot.quat_to_mat(np.asarray(humanoid.MJ_MODEL.body_quat[humanoid.body_index("pelvis") + 1], np.float64))
    names = ("abdomen_z", "abdomen_y", "abdomen_x")
    chain = [q_lw, humanoid.joint(names[0]).axis, humanoid.joint(names[1]).axis, q_pel, humanoid.joint(names[2]).axis]
    q = _solve_hinges(np.swapaxes(r_tor, -1, -2) @ r_pel, chain)
    for k, nm in enumerate(names):
        joints[:, humanoid.JOINT_INDEX[nm]] = q[:, k]

    for side in ("left", "right"):
        knee = humanoid.joint(f"{side}_knee")
        r_shin = frame(
            p[f"{side}_foot"] - p[f"{side}_leg"],
            p[f"{side}_toe"] - p[f"{side}_foot"],
            _body_vector(f"{side}_leg", f"{side}_foot", f"{side}_shin"),
            _body_vector(f"{side}_foot", f"{side}_toe", f"{side}_shin"),
        )
        knee_world = np.einsum("fab,b->fa", r_shin, np.asarray(knee.axis))
        r_thigh = frame(
            p[f"{side}_leg"] - p[f"{side}_up_leg"],
            knee_world,
            _body_vector(f"{side}_up_leg", f"{side}_leg", f"{side}_thigh"),
            np.asarray(knee.axis),
        )
        hips = (f"{side}_hip_x", f"{side}_hip_z", f"{side}_hip_y")
        q_thigh = rot.quat_to_mat(np.asarray(humanoid.MJ_MODEL.body_quat[humanoid.body_index(f"{side}_thigh") + 1], np.float64))
        q = _solve_hinges(np.swapaxes(r_pel, -1, -2) @ r_thigh, [q_thigh] + [humanoid.joint(n).axis for n in hips])
        for k, nm in enumerate(hips):
            joints[:, humanoid.JOINT_INDEX[nm]] = q[:, k]
        q_shin = rot.quat_to_mat(np.asarray(humanoid.MJ_MODEL.body_quat[humanoid.body_index(f"{side}_shin") + 1], np.float64))
        joints[:, knee.index] = rot.twist_angle(q_shin.T @ np.swapaxes(r_thigh, -1, -2) @ r_shin, knee.axis)

        arm = motions.ARMS[side]
        upper = np.einsum("fba,fb->fa", r_tor, p[f"{side}_fore_arm"] - p[f"{side}_arm"])  # torso frame
        q1, q2 = arm.shoulder(upper)
        joints[:, humanoid.JOINT_INDEX[arm.names[0]]] = q1
        joints[:, humanoid.JOINT_INDEX[arm.names[1]]] = q2
        fore = p[f"{side}_hand"] - p[f"{side}_fore_arm"]
        cos = np.sum(rot.normalize(p[f"{side}_fore_arm"] - p[f"{side}_arm"]) * rot.normalize(fore), -1)
        joints[:, humanoid.JOINT_INDEX[arm.names[2]]] = arm.elbow(np.arccos(np.clip(cos, -1.0, 1.0)))

    joints = np.clip(joints, humanoid.JOINT_LOWER, humanoid.JOINT_UPPER)
    root_quat = rot.mat_to_quat(r_tor)
    # Root position: put the humanoid's hip centre on the BVH hips.
    q0 = humanoid.pose_to_qpos(np.zeros((f, 3)), root_quat, joints).astype(np.float32)
    kin = humanoid.tree_kinematics_host(q0)
    # The anatomical hip centre is the midpoint of the two UpLeg joints (LAFAN1's Hips joint sits a few
    # centimetres above it); the humanoid's "hips" landmark is the midpoint of its hip anchors.
    hip_centre = 0.5 * (p["left_up_leg"] + p["right_up_leg"])
    root_pos = hip_centre - np.asarray(_landmark_world(kin, "hips"), np.float64)
    if config.ground:
        kin = humanoid.tree_kinematics_host(humanoid.pose_to_qpos(root_pos, root_quat, joints).astype(np.float32))
        feet = kin.ee_pos[:, [humanoid.END_EFFECTORS.index("left_foot"), humanoid.END_EFFECTORS.index("right_foot")], 2]
        root_pos[:, 2] += humanoid.FOOT_RADIUS - np.percentile(feet.min(axis=1), 10)
    clip_name = name or Path(motion.source).stem.strip("<>")
    clip = make_clip(root_pos, root_quat, joints, motion.fps, clip_name)
    if config.fps is not None:
        clip = resample_clip(clip, config.fps)
    return clip


def load_clip(
    path: str | Path, config: RetargetConfig | None = None, *, seconds: tuple[float, float] | None = None
) -> MotionClip:
    """Parse and retarget a BVH file; ``seconds=(start, end)`` keeps that span (LAFAN1 clips are long,
    the thesis uses 1–3 s)."""
    motion = parse_bvh(path)
    if seconds is not None:
        start, end = seconds
        i0, i1 = int(round(start * motion.fps)), int(round(end * motion.fps)) + 1
        if not (0 <= i0 < i1 <= motion.num_frames):
            raise ValueError(
                f"{path}: seconds={seconds} is outside the file's 0..{(motion.num_frames - 1) / motion.fps:.2f} s"
            )
        motion = dataclasses.replace(motion, frames=motion.frames[i0:i1])
    return retarget(motion, config)
