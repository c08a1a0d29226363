"""BVH motion files: parser, writer, skeleton forward kinematics and retargeting onto the Brax humanoid.

The thesis retargets 1–3 s LAFAN1 clips (Harvey et al. 2020) onto its character for the style
discriminators (§4.5.1).  This module does the same for the 17-hinge Brax humanoid
(:mod:`jaxprior.envs.humanoid`), so that a downloaded LAFAN1 ``.bvh`` becomes a
:class:`~jaxprior.stride.motion.motions.MotionClip` just like the procedural clips.

**BVH reading.**  ``HIERARCHY`` with one ``ROOT``, nested ``JOINT`` / ``End Site`` blocks, ``OFFSET x y z``
and ``CHANNELS n ...`` with any order of ``X/Y/Zposition`` and ``X/Y/Zrotation``; ``MOTION`` with
``Frames:``, ``Frame Time:`` and one line of ``sum(n)`` numbers per frame.  Rotation channels are read
as intrinsic Euler angles in degrees in the listed order (``Zrotation Yrotation Xrotation`` means
``R = R_z R_y R_x``).  A joint's translation from its parent is its ``OFFSET``, with the components that
have position channels replaced by the channel values (root position channels are the usual case).
Errors raise :class:`BVHError` naming the file and line.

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
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from jaxprior.envs import humanoid as H
from jaxprior.stride.motion import motions as M
from jaxprior.envs import rotations as rot

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CHANNEL_LOOKUP = {c.lower(): c for c in CHANNEL_NAMES}


class BVHError(ValueError):
    """A BVH file does not follow the format; the message names the file and line."""


@dataclasses.dataclass(frozen=True)
class BVHJoint:
    """One joint of a BVH skeleton.

    Attributes:
      name: joint name.
      parent: index of the parent joint, -1 for the root.
      offset: ``(3,)`` translation from the parent joint in the parent's frame (file units).
      channels: channel names in file order, e.g. ``("Zrotation", "Yrotation", "Xrotation")``.
      end_sites: offsets of the ``End Site`` blocks of this joint (usually zero or one).
    """

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple[str, ...]
    end_sites: tuple[np.ndarray, ...] = ()


@dataclasses.dataclass
class BVHMotion:
    """A parsed (or generated) BVH file: skeleton and per-frame channel values.

    ``frames`` is ``(F, C)`` with the channels of all joints concatenated in joint order; ``source`` is the
    file it came from (used in messages and as the default clip name).
    """

    joints: tuple[BVHJoint, ...]
    frames: np.ndarray
    frame_time: float
    source: str = "<memory>"

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def num_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        for i, j in enumerate(self.joints):
            if j.name == name:
                return i
        raise KeyError(f"{self.source}: no joint {name!r}; the skeleton has {self.names}")

    def channel_starts(self) -> np.ndarray:
        """Index of each joint's first channel in a frame row."""
        counts = [len(j.channels) for j in self.joints]
        return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)


# --------------------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------------------


class _Tokens:
    """Whitespace tokens of the HIERARCHY part, each with its line number."""

    def __init__(self, lines: list[tuple[int, str]], source: str):
        self.items = [(tok, ln) for ln, text in lines for tok in text.split()]
        self.pos = 0
        self.source = source
        self.last_line = lines[-1][0] if lines else 1

    def error(self, message: str, line: int | None = None) -> BVHError:
        if line is None:
            line = self.items[self.pos][1] if self.pos < len(self.items) else self.last_line
        return BVHError(f"{self.source}:{line}: {message}")

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.error(f"expected {what}, got the end of the hierarchy")
        tok = self.items[self.pos]
        self.pos += 1
        return tok

    def expect(self, word: str) -> int:
        tok, ln = self.next(repr(word))
        if tok.lower() != word.lower():
            raise self.error(f"expected {word!r}, got {tok!r}", ln)
        return ln

    def number(self, what: str) -> float:
        tok, ln = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise self.error(f"expected {what} (a number), got {tok!r}", ln) from None
        if not math.isfinite(value):
            raise self.error(f"expected {what} (a finite number), got {tok!r}", ln)
        return value

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None


def _parse_joint(tk: _Tokens, name: str, parent: int, out: list) -> None:
    tk.expect("{")
    tk.expect("OFFSET")
    offset = np.asarray([tk.number("OFFSET x"), tk.number("OFFSET y"), tk.number("OFFSET z")])
    channels: tuple[str, ...] = ()
    if (tk.peek() or "").upper() == "CHANNELS":
        tk.next("CHANNELS")
        count_tok, ln = tk.next("the channel count")
        if not count_tok.isdigit():
            raise tk.error(f"expected the channel count of joint {name!r} (an integer), got {count_tok!r}", ln)
        names = []
        for _ in range(int(count_tok)):
            ch, ln = tk.next(f"a channel name of joint {name!r}")
            if ch.lower() not in _CHANNEL_LOOKUP:
                raise tk.error(f"expected a channel name {CHANNEL_NAMES} for joint {name!r}, got {ch!r}", ln)
            names.append(_CHANNEL_LOOKUP[ch.lower()])
        if len(set(names)) != len(names):
            raise tk.error(f"joint {name!r} lists a channel twice: {names}", ln)
        channels = tuple(names)
    index = len(out)
    out.append(BVHJoint(name, parent, offset, channels))
    end_sites = []
    while True:
        tok, ln = tk.next(f"JOINT, End Site or '}}' closing joint {name!r}")
        word = tok.upper()
        if word == "}":
            break
        if word == "JOINT":
            child, _ = tk.next("a joint name")
            _parse_joint(tk, child, index, out)
        elif word == "END":
            site, ln2 = tk.next("'Site'")
            if site.lower() != "site":
                raise tk.error(f"expected 'End Site', got 'End {site}'", ln2)
            tk.expect("{")
            tk.expect("OFFSET")
            end_sites.append(np.asarray([tk.number("OFFSET x"), tk.number("OFFSET y"), tk.number("OFFSET z")]))
            tk.expect("}")
        else:
            raise tk.error(f"expected JOINT, End Site or '}}' inside joint {name!r}, got {tok!r}", ln)
    out[index] = dataclasses.replace(out[index], end_sites=tuple(end_sites))


def parse_bvh_text(text: str, source: str = "<string>") -> BVHMotion:
    """Parse BVH text; ``source`` names it in error messages."""
    lines = text.splitlines()
    motion_at = None
    for i, line in enumerate(lines):
        if line.strip().upper() == "MOTION":
            motion_at = i
            break
    if motion_at is None:
        raise BVHError(f"{source}:{len(lines)}: expected a MOTION section, found none")
    tk = _Tokens([(i + 1, ln) for i, ln in enumerate(lines[:motion_at])], source)
    tk.expect("HIERARCHY")
    tok, ln = tk.next("ROOT")
    if tok.upper() != "ROOT":
        raise tk.error(f"expected ROOT, got {tok!r}", ln)
    root_name, _ = tk.next("the root joint name")
    joints: list[BVHJoint] = []
    _parse_joint(tk, root_name, -1, joints)
    if tk.peek() is not None:
        extra, ln = tk.next("nothing")
        raise tk.error(f"expected MOTION after the root joint's '}}' (one ROOT only), got {extra!r}", ln)

    # MOTION: "Frames: N", "Frame Time: dt", then one frame per line.
    cursor = motion_at + 1

    def header(prefix: str) -> tuple[str, int]:
        nonlocal cursor
        while cursor < len(lines) and not lines[cursor].strip():
            cursor += 1
        if cursor >= len(lines):
            raise BVHError(f"{source}:{cursor}: expected '{prefix} ...', got the end of the file")
        line = lines[cursor].strip()
        cursor += 1
        if not line.lower().startswith(prefix.lower()):
            raise BVHError(f"{source}:{cursor}: expected '{prefix} ...', got {line[:40]!r}")
        return line[len(prefix) :].strip(), cursor

    value, ln = header("Frames:")
    if not value.isdigit():
        raise BVHError(f"{source}:{ln}: expected a frame count after 'Frames:', got {value!r}")
    n_frames = int(value)
    value, ln = header("Frame Time:")
    try:
        frame_time = float(value)
    except ValueError:
        raise BVHError(f"{source}:{ln}: expected a number after 'Frame Time:', got {value!r}") from None
    if not (frame_time > 0 and math.isfinite(frame_time)):
        raise BVHError(f"{source}:{ln}: expected a positive frame time, got {value!r}")
    n_channels = sum(len(j.channels) for j in joints)
    rows = []
    for i in range(cursor, len(lines)):
        text_line = lines[i].strip()
        if not text_line:
            continue
        if len(rows) == n_frames:
            raise BVHError(f"{source}:{i + 1}: expected {n_frames} frames as declared by 'Frames:', found more")
        parts = text_line.split()
        if len(parts) != n_channels:
            raise BVHError(
                f"{source}:{i + 1}: expected {n_channels} channel values in frame {len(rows)}, got {len(parts)}"
            )
        try:
            row = [float(p) for p in parts]
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise BVHError(f"{source}:{i + 1}: expected numbers in frame {len(rows)}, got {bad!r}") from None
        if not all(math.isfinite(v) for v in row):
            raise BVHError(f"{source}:{i + 1}: frame {len(rows)} has a non-finite value")
        rows.append(row)
    if len(rows) != n_frames:
        raise BVHError(f"{source}:{len(lines)}: expected {n_frames} frames as declared by 'Frames:', found {len(rows)}")
    frames = np.asarray(rows, np.float64).reshape(n_frames, n_channels)
    return BVHMotion(tuple(joints), frames, frame_time, source)


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def parse_bvh(path: str | Path) -> BVHMotion:
    """Parse a ``.bvh`` file (errors name the file and line)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise BVHError(f"{path}: cannot read the file ({e})") from e
    return parse_bvh_text(text, str(path))


# --------------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------------


def format_bvh(motion: BVHMotion, precision: int = 6) -> str:
    """BVH text of ``motion`` (tab-indented hierarchy, one frame per line)."""
    children: dict[int, list[int]] = {i: [] for i in range(len(motion.joints))}
    for i, j in enumerate(motion.joints):
        if j.parent >= 0:
            children[j.parent].append(i)
    fmt = f"{{:.{precision}f}}"
    out = ["HIERARCHY"]

    def emit(i: int, depth: int):
        j = motion.joints[i]
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if j.parent < 0 else 'JOINT'} {j.name}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET " + " ".join(fmt.format(v) for v in j.offset))
        if j.channels:
            out.append(f"{pad}\tCHANNELS {len(j.channels)} " + " ".join(j.channels))
        for c in children[i]:
            emit(c, depth + 1)
        for site in j.end_sites:
            out.append(f"{pad}\tEnd Site")
            out.append(f"{pad}\t{{")
            out.append(f"{pad}\t\tOFFSET " + " ".join(fmt.format(v) for v in site))
            out.append(f"{pad}\t}}")
        out.append(f"{pad}}}")

    roots = [i for i, j in enumerate(motion.joints) if j.parent < 0]
    if len(roots) != 1:
        raise BVHError(f"{motion.source}: expected exactly one root joint, got {len(roots)}")
    emit(roots[0], 0)
    out.append("MOTION")
    out.append(f"Frames: {motion.num_frames}")
    out.append(f"Frame Time: {motion.frame_time:.8f}")
    for row in motion.frames:
        out.append(" ".join(fmt.format(v) for v in row))
    return "\n".join(out) + "\n"


def write_bvh(obj, path: str | Path, **clip_options) -> Path:
    """Write a :class:`BVHMotion`, or a :class:`~jaxprior.stride.motion.motions.MotionClip` (converted by
    :func:`clip_to_bvh` with ``clip_options``), to ``path``."""
    if isinstance(obj, M.MotionClip):
        obj = clip_to_bvh(obj, **clip_options)
    elif clip_options:
        raise TypeError(f"write_bvh: options {sorted(clip_options)} apply only to a MotionClip")
    if not isinstance(obj, BVHMotion):
        raise TypeError(f"write_bvh: expected a BVHMotion or MotionClip, got {type(obj).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(format_bvh(obj))
    return path


# --------------------------------------------------------------------------------------------------
# Skeleton forward kinematics
# --------------------------------------------------------------------------------------------------


def bvh_forward_kinematics(motion: BVHMotion) -> tuple[np.ndarray, np.ndarray]:
    """Global joint positions ``(F, J, 3)`` (file units and axes) and rotations ``(F, J, 3, 3)``."""
    f = motion.num_frames
    starts = motion.channel_starts()
    pos = np.zeros((f, len(motion.joints), 3))
    mats = np.zeros((f, len(motion.joints), 3, 3))
    for i, j in enumerate(motion.joints):
        t = np.broadcast_to(j.offset, (f, 3)).copy()
        order, angles = "", []
        for k, ch in enumerate(j.channels):
            values = motion.frames[:, starts[i] + k]
            axis = "xyz".index(ch[0].lower())
            if ch.endswith("position"):
                t[:, axis] = values
            else:
                order += ch[0].lower()
                angles.append(np.radians(values))
        local = rot.euler_to_mat(np.stack(angles, -1), order) if order else np.broadcast_to(np.eye(3), (f, 3, 3))
        if j.parent < 0:
            pos[:, i], mats[:, i] = t, local
        else:
            pr = mats[:, j.parent]
            pos[:, i] = pos[:, j.parent] + np.einsum("fab,fb->fa", pr, t)
            mats[:, i] = pr @ local
    return pos, mats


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
    return np.asarray(H.joint(name).anchor, np.float64)


def _body_pos(name: str) -> np.ndarray:
    return np.asarray(H.MJ_MODEL.body_pos[H.body_index(name) + 1], np.float64)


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
            H.MJ_MODEL.geom_pos[H.END_EFFECTOR_GEOM_IDS[H.END_EFFECTORS.index(f"{side}_foot")]], np.float64
        )
        lm[f"{side}_up_leg"] = (f"{side}_thigh", _joint_anchor(f"{side}_hip_x"))
        lm[f"{side}_leg"] = (f"{side}_shin", knee)
        lm[f"{side}_foot"] = (f"{side}_shin", foot)
        lm[f"{side}_toe"] = (f"{side}_shin", foot + np.asarray([0.10, 0.0, -0.05]))
        lm[f"{side}_arm"] = (f"{side}_upper_arm", _joint_anchor(f"{side}_shoulder1"))
        lm[f"{side}_fore_arm"] = (f"{side}_lower_arm", _joint_anchor(f"{side}_elbow"))
        hand = np.asarray(
            H.MJ_MODEL.geom_pos[H.END_EFFECTOR_GEOM_IDS[H.END_EFFECTORS.index(f"{side}_hand")]], np.float64
        )
        lm[f"{side}_hand"] = (f"{side}_lower_arm", hand)
        shoulder = _body_pos(f"{side}_upper_arm")
        lm[f"{side}_shoulder"] = ("torso", np.asarray([0.0, 0.45 * shoulder[1], shoulder[2]]))
    # The abdomen anchors, expressed in the frames of the bodies that carry them.
    lw_quat = H.MJ_MODEL.body_quat[H.body_index("lwaist") + 1]
    pel_quat = H.MJ_MODEL.body_quat[H.body_index("pelvis") + 1]
    pel_in_lw = _body_pos("pelvis") + rot.quat_rotate(np.asarray(pel_quat, np.float64), _joint_anchor("abdomen_x"))
    lm["spine"] = ("lwaist", pel_in_lw)
    lw_in_torso = _body_pos("lwaist") + rot.quat_rotate(np.asarray(lw_quat, np.float64), _joint_anchor("abdomen_z"))
    lm["spine1"] = ("torso", lw_in_torso)
    head = np.asarray(H.MJ_MODEL.geom_pos[H.END_EFFECTOR_GEOM_IDS[H.END_EFFECTORS.index("head")]], np.float64)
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


def _landmark_world(kin: H.Kinematics, role: str) -> np.ndarray:
    body, local = LANDMARKS[role]
    b = H.body_index(body)
    return kin.body_pos[:, b] + rot.quat_rotate(kin.body_quat[:, b], local)


@functools.lru_cache(maxsize=1)
def _zero_pose_kinematics() -> H.Kinematics:
    q = np.zeros((1, H.QPOS_SIZE), np.float32)
    q[0, 3] = 1.0
    kin = H.tree_kinematics_host(q)
    return H.Kinematics(
        *(
            np.asarray(a, np.float64)
            for a in (kin.body_pos, kin.body_quat, kin.body_lin_vel, kin.body_ang_vel, kin.ee_pos)
        )
    )


def clip_to_bvh(
    clip: M.MotionClip,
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
    kin = H.tree_kinematics_host(np.asarray(clip.qpos()))
    body_mats = np.asarray(rot.quat_to_mat(np.asarray(kin.body_quat, np.float64)))  # (T, 13, 3, 3)
    # Global joint frames in file axes: G = A R_body Aᵀ C.
    glob = {r: a @ body_mats[:, H.body_index(LANDMARKS[r][0])] @ a.T @ rest[r] for r in roles}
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
    b = H.body_index(body)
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


def retarget(motion: BVHMotion, config: RetargetConfig | None = None, *, name: str | None = None) -> M.MotionClip:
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
    joints = np.zeros((f, H.NUM_JOINTS))

    # Abdomen: torso -> lwaist (fixed rotation, abdomen_z, abdomen_y) -> pelvis (fixed rotation, abdomen_x).
    q_lw = rot.quat_to_mat(np.asarray(H.MJ_MODEL.body_quat[H.body_index("lwaist") + 1], np.float64))
    q_pel = rot.quat_to_mat(np.asarray(H.MJ_MODEL.body_quat[H.body_index("pelvis") + 1], np.float64))
    names = ("abdomen_z", "abdomen_y", "abdomen_x")
    chain = [q_lw, H.joint(names[0]).axis, H.joint(names[1]).axis, q_pel, H.joint(names[2]).axis]
    q = _solve_hinges(np.swapaxes(r_tor, -1, -2) @ r_pel, chain)
    for k, nm in enumerate(names):
        joints[:, H.JOINT_INDEX[nm]] = q[:, k]

    for side in ("left", "right"):
        knee = H.joint(f"{side}_knee")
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
        q_thigh = rot.quat_to_mat(np.asarray(H.MJ_MODEL.body_quat[H.body_index(f"{side}_thigh") + 1], np.float64))
        q = _solve_hinges(np.swapaxes(r_pel, -1, -2) @ r_thigh, [q_thigh] + [H.joint(n).axis for n in hips])
        for k, nm in enumerate(hips):
            joints[:, H.JOINT_INDEX[nm]] = q[:, k]
        q_shin = rot.quat_to_mat(np.asarray(H.MJ_MODEL.body_quat[H.body_index(f"{side}_shin") + 1], np.float64))
        joints[:, knee.index] = rot.twist_angle(q_shin.T @ np.swapaxes(r_thigh, -1, -2) @ r_shin, knee.axis)

        arm = M.ARMS[side]
        upper = np.einsum("fba,fb->fa", r_tor, p[f"{side}_fore_arm"] - p[f"{side}_arm"])  # torso frame
        q1, q2 = arm.shoulder(upper)
        joints[:, H.JOINT_INDEX[arm.names[0]]] = q1
        joints[:, H.JOINT_INDEX[arm.names[1]]] = q2
        fore = p[f"{side}_hand"] - p[f"{side}_fore_arm"]
        cos = np.sum(rot.normalize(p[f"{side}_fore_arm"] - p[f"{side}_arm"]) * rot.normalize(fore), -1)
        joints[:, H.JOINT_INDEX[arm.names[2]]] = arm.elbow(np.arccos(np.clip(cos, -1.0, 1.0)))

    joints = np.clip(joints, H.JOINT_LOWER, H.JOINT_UPPER)
    root_quat = rot.mat_to_quat(r_tor)
    # Root position: put the humanoid's hip centre on the BVH hips.
    q0 = H.pose_to_qpos(np.zeros((f, 3)), root_quat, joints).astype(np.float32)
    kin = H.tree_kinematics_host(q0)
    # The anatomical hip centre is the midpoint of the two UpLeg joints (LAFAN1's Hips joint sits a few
    # centimetres above it); the humanoid's "hips" landmark is the midpoint of its hip anchors.
    hip_centre = 0.5 * (p["left_up_leg"] + p["right_up_leg"])
    root_pos = hip_centre - np.asarray(_landmark_world(kin, "hips"), np.float64)
    if config.ground:
        kin = H.tree_kinematics_host(H.pose_to_qpos(root_pos, root_quat, joints).astype(np.float32))
        feet = kin.ee_pos[:, [H.END_EFFECTORS.index("left_foot"), H.END_EFFECTORS.index("right_foot")], 2]
        root_pos[:, 2] += H.FOOT_RADIUS - np.percentile(feet.min(axis=1), 10)
    clip_name = name or Path(motion.source).stem.strip("<>")
    clip = M.make_clip(root_pos, root_quat, joints, motion.fps, clip_name)
    if config.fps is not None:
        clip = M.resample_clip(clip, config.fps)
    return clip


def load_clip(
    path: str | Path, config: RetargetConfig | None = None, *, seconds: tuple[float, float] | None = None
) -> M.MotionClip:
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
