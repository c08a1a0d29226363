"""BVH motion files: parser, writer and skeleton forward kinematics.

The thesis retargets 1–3 s LAFAN1 clips (Harvey et al. 2020) onto its character for the style
discriminators (§4.5.1). This module reads and writes the ``.bvh`` files; their retargeting onto the Brax
humanoid is :mod:`jaxprior.stride.motion.retarget`.

**BVH reading.**  ``HIERARCHY`` with one ``ROOT``, nested ``JOINT`` / ``End Site`` blocks, ``OFFSET x y z``
and ``CHANNELS n ...`` with any order of ``X/Y/Zposition`` and ``X/Y/Zrotation``; ``MOTION`` with
``Frames:``, ``Frame Time:`` and one line of ``sum(n)`` numbers per frame.  Rotation channels are read
as intrinsic Euler angles in degrees in the listed order (``Zrotation Yrotation Xrotation`` means
``R = R_z R_y R_x``).  A joint's translation from its parent is its ``OFFSET``, with the components that
have position channels replaced by the channel values (root position channels are the usual case).
Errors raise :class:`BVHError` naming the file and line.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from jaxprior.envs import rotations as rot
from jaxprior.stride.motion.clip import MotionClip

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
    """Write a :class:`BVHMotion`, or a :class:`~jaxprior.stride.motion.clip.MotionClip` (converted by
    :func:`jaxprior.stride.motion.retarget.clip_to_bvh` with ``clip_options``), to ``path``."""
    if isinstance(obj, MotionClip):
        from jaxprior.stride.motion.retarget import clip_to_bvh  # retarget reads BVH through this module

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
