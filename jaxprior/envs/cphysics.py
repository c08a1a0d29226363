"""MuJoCo's own C engine as a physics engine for jaxprior's envs, and the ``physics = mjx | mujoco | auto`` choice.

MJX is MuJoCo re-implemented in JAX for accelerators; on a CPU, MuJoCo's C engine steps the same MJCF many
times faster (``benchmarks/physics_engines.py``).  An env built with ``physics="mujoco"`` keeps its whole
logic in JAX (hydraulics constants, events, rewards, observations, resets: written once, shared with the
MJX engine) and hands only the physics of a batched env step to C: one host call per env step
(``jax.pure_callback`` with ``vmap_method="broadcast_all"``, so a ``vmap`` over worlds becomes one call for
all of them) steps every world on MuJoCo's batch thread pool (``mujoco/mjbatch.h``: ``mjb_apply``, one
``mjData`` per thread), in the small C kernel ``cphysics.c`` next to this file, which is compiled on first
use with the system C compiler against the ``libmujoco`` of the installed ``mujoco`` wheel.

**State.**  A world's physics state is a :class:`CData`: its ``mjSTATE_INTEGRATION`` row (time, qpos, qvel,
warm start, ...) in float64, kept bit-exact as ``uint32`` pairs (JAX runs in float32), plus float32 copies of
``qpos``/``qvel`` and ``subtree_com`` for the JAX side.  An env state is therefore still a pure value:
checkpoints, kill-and-resume and ``jnp.where`` auto-resets work unchanged, and stepping is deterministic
(bit-identical at any thread count).  Editing ``qpos``/``qvel`` in JAX (a reset's start pose) takes effect:
an entry that differs from the float64 row rounded to float32 replaces the row's value.

**Which engine.**  :func:`resolve` maps ``auto`` to ``mujoco`` when JAX's default backend is the CPU and to
``mjx`` otherwise (the environment variable ``JAXPRIOR_PHYSICS=mjx|mujoco`` overrides ``auto``, e.g. to run
the test suite on either engine).  ``mujoco`` with JAX's default device on an accelerator is refused (the
worlds would make a device-host round trip every step); ``mjx`` on the CPU works and says once that it is
slower.  Brax's own ``ppo.train`` drives the MJX engine only (it needs a Brax ``System`` pipeline).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import sys
import tempfile
import threading
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

ENGINES = ("auto", "mjx", "mujoco")
_SRC = Path(__file__).with_name("cphysics.c")
_warned_mjx_cpu = False


def resolve(physics: str, what: str = "physics") -> str:
    """``"mjx"`` or ``"mujoco"`` for a config's ``physics`` value; refuses ``mujoco`` on an accelerator."""
    if physics not in ENGINES:
        raise ValueError(f"{what}: physics must be one of {', '.join(ENGINES)}, got {physics!r}")
    backend = jax.default_backend()
    if physics == "auto":
        override = os.environ.get("JAXPRIOR_PHYSICS", "")
        if override:
            if override not in ("mjx", "mujoco"):
                raise ValueError(f"JAXPRIOR_PHYSICS must be mjx or mujoco, got {override!r}")
            physics = override
        else:
            physics = "mujoco" if backend == "cpu" else "mjx"
    if physics == "mujoco" and backend != "cpu":
        raise ValueError(
            f"{what}: physics=mujoco steps the worlds on the host CPU, but JAX's default device is {backend}: "
            "use physics=mjx (or auto) on an accelerator"
        )
    global _warned_mjx_cpu
    if physics == "mjx" and backend == "cpu" and not _warned_mjx_cpu:
        _warned_mjx_cpu = True
        print("note: physics=mjx on the CPU is several times slower than physics=mujoco (MuJoCo's C engine)",
              file=sys.stderr)
    return physics


# ---------------------------------------------------------------------------------------------- building
_lib = None
_lib_lock = threading.Lock()


def _mujoco_paths():
    import mujoco

    root = Path(mujoco.__file__).parent
    libs = sorted(root.glob("libmujoco.so*"))
    if not libs:
        raise RuntimeError(f"physics=mujoco: no libmujoco.so in {root}")
    return root / "include", libs[0], mujoco.__version__


def library() -> ctypes.CDLL:
    """The compiled kernel (built on first use into ``$JAXPRIOR_CACHE``, else ``$XDG_CACHE_HOME/jaxprior`` or
    ``~/.cache/jaxprior``; its name holds a hash of the source and of the mujoco version, so an edit rebuilds)."""
    global _lib
    with _lib_lock:
        if _lib is not None:
            return _lib
        import mujoco  # noqa: F401  (loads libmujoco into the process first)

        inc, so, version = _mujoco_paths()
        src = _SRC.read_bytes()
        key = hashlib.sha256(src + version.encode() + str(so).encode()).hexdigest()[:16]
        xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        cache = Path(os.environ.get("JAXPRIOR_CACHE") or Path(xdg) / "jaxprior")
        cache.mkdir(parents=True, exist_ok=True)
        out = cache / f"cphysics-{key}.so"
        if not out.exists():
            cc = os.environ.get("CC", "cc")
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=cache)
            os.close(fd)
            cmd = [cc, "-O2", "-shared", "-fPIC", f"-I{inc}", str(_SRC), "-o", tmp, str(so),
                   f"-Wl,-rpath,{so.parent}", "-lm"]
            try:
                r = subprocess.run(cmd, capture_output=True, text=True)
            except FileNotFoundError:
                os.unlink(tmp)
                raise RuntimeError(f"physics=mujoco needs a C compiler ({cc}) to build {_SRC.name}; "
                                   "install one or use physics=mjx") from None
            if r.returncode:
                os.unlink(tmp)
                raise RuntimeError(f"physics=mujoco: building {_SRC.name} failed:\n{r.stderr}")
            os.replace(tmp, out)  # atomic: parallel test workers may build at once
        lib = ctypes.CDLL(str(out))
        lib.cp_make.restype = ctypes.c_void_p
        lib.cp_make.argtypes = [ctypes.c_void_p, ctypes.c_long, ctypes.c_int, ctypes.c_int, ctypes.c_char_p,
                                ctypes.c_int]
        lib.cp_free.argtypes = [ctypes.c_void_p]
        lib.cp_nstate.argtypes = [ctypes.c_void_p]
        lib.cp_nthread.argtypes = [ctypes.c_void_p]
        lib.cp_excavator_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        lib.cp_frames_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        _lib = lib
        return lib


def default_threads() -> int:
    """Threads of a batch: ``$JAXPRIOR_PHYSICS_THREADS`` or every core this process may use."""
    env = os.environ.get("JAXPRIOR_PHYSICS_THREADS")
    if env:
        return max(1, int(env))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class _Handle:
    def __init__(self, lib, mjb: np.ndarray, nsim: int, nthread: int):
        err = ctypes.create_string_buffer(512)
        self.lib = lib
        self.ptr = lib.cp_make(mjb.ctypes.data, mjb.size, nsim, nthread, err, 512)
        if not self.ptr:
            raise RuntimeError(f"physics=mujoco: mjb_makeBatch failed: {err.value.decode()}")
        self.lock = threading.Lock()

    def __del__(self):
        if getattr(self, "ptr", None):
            self.lib.cp_free(self.ptr)
            self.ptr = None


class Worlds:
    """The C-engine side of one MuJoCo model: batches of any size on a shared thread pool."""

    def __init__(self, mj_model, nthread: int | None = None):
        import mujoco

        self.model = mj_model
        self.nq, self.nv, self.nu, self.nbody = mj_model.nq, mj_model.nv, mj_model.nu, mj_model.nbody
        self.nstate = int(mujoco.mj_stateSize(mj_model, mujoco.mjtState.mjSTATE_INTEGRATION))
        self._mjb = np.empty(mujoco.mj_sizeModel(mj_model), np.uint8)
        mujoco.mj_saveModel(mj_model, None, self._mjb)
        self.nthread = nthread or default_threads()
        self._handles: dict[int, _Handle] = {}
        self._lock = threading.Lock()

    def handle(self, nsim: int) -> _Handle:
        with self._lock:
            h = self._handles.get(nsim)
            if h is None:
                h = self._handles[nsim] = _Handle(library(), self._mjb, nsim, min(self.nthread, nsim))
            return h

    def data(self, d) -> "CData":
        """A :class:`CData` from a C ``MjData`` (its integration state and positions)."""
        import mujoco

        row = np.empty(self.nstate, np.float64)
        mujoco.mj_getState(self.model, d, row, mujoco.mjtState.mjSTATE_INTEGRATION)
        return CData(
            raw=row.view(np.uint32).copy(),
            qpos=np.asarray(d.qpos, np.float32),
            qvel=np.asarray(d.qvel, np.float32),
            subtree_com=np.asarray(d.subtree_com, np.float32),
            ctrl=np.asarray(d.ctrl, np.float32),
        )


@struct.dataclass
class CData:
    """Physics state of one world under ``physics=mujoco`` (see the module docstring)."""

    raw: jax.Array  # (2 * nstate,) uint32: the mjSTATE_INTEGRATION row, float64 bits
    qpos: jax.Array  # (nq,) float32
    qvel: jax.Array  # (nv,) float32
    subtree_com: jax.Array  # (nbody, 3) float32, of the positions before the last substep (as after mjx.step)
    ctrl: jax.Array  # (nu,) float32: the controls of the last substep (an input only of the humanoid's kernel)


def _ptr(a: np.ndarray):
    return ctypes.c_void_p(a.ctypes.data)


def flat_host(x, dtype, nsim, *tail) -> np.ndarray:
    """``x`` as a C-contiguous host array of ``dtype`` and shape ``(nsim, *tail)`` (what the C step reads)."""
    return np.ascontiguousarray(np.asarray(x, dtype).reshape(nsim, *tail))


def host_call(fn, shapes: dict, *args):
    """``jax.pure_callback`` of ``fn`` batched over worlds (``vmap`` gives one call for the whole batch)."""
    keys = list(shapes)
    out_shape = tuple(shapes[k] for k in keys)

    def host(*xs):
        lead = np.shape(xs[0])[: np.ndim(xs[0]) - len(args_shapes[0])]
        nsim = int(np.prod(lead)) if lead else 1
        res = fn(nsim, *xs)
        return tuple(np.asarray(res[k]).reshape(tuple(lead) + tuple(shapes[k].shape)).astype(shapes[k].dtype, copy=False)
                     for k in keys)

    args_shapes = [jnp.shape(a) for a in args]
    out = jax.pure_callback(host, out_shape, *args, vmap_method="broadcast_all")
    return dict(zip(keys, out))


# ------------------------------------------------------------------------------------- ctypes structs
class ExcavatorArgs(ctypes.Structure):
    _fields_ = [
        ("n_physics", ctypes.c_int),
        ("dt", ctypes.c_double),
        ("alpha", ctypes.c_double * 4),
        ("amax", ctypes.c_double * 4),
        ("emax", ctypes.c_double * 4),
        ("ff", ctypes.c_double * 4),
        ("lo", ctypes.c_double * 4),
        ("hi", ctypes.c_double * 4),
        ("qadr", ctypes.c_int * 4),
        ("dadr", ctypes.c_int * 4),
        ("n_objects", ctypes.c_int),
        ("g_arm", ctypes.c_void_p),
        ("g_obj", ctypes.c_void_p),
        ("g_ground", ctypes.c_void_p),
        ("g_bucket", ctypes.c_void_p),
        ("g_machine", ctypes.c_void_p),
        ("n_pairs", ctypes.c_int),
        ("pairs", ctypes.c_void_p),
        ("distmax", ctypes.c_double),
        ("state_in", ctypes.c_void_p),
        ("qpos32", ctypes.c_void_p),
        ("qvel32", ctypes.c_void_p),
        ("q_ref", ctypes.c_void_p),
        ("v_ref", ctypes.c_void_p),
        ("v_cmd", ctypes.c_void_p),
        ("ongoing", ctypes.c_void_p),
        ("state_out", ctypes.c_void_p),
        ("qpos_out", ctypes.c_void_p),
        ("qvel_out", ctypes.c_void_p),
        ("q_ref_out", ctypes.c_void_p),
        ("v_ref_out", ctypes.c_void_p),
        ("d_min", ctypes.c_void_p),
        ("d_last", ctypes.c_void_p),
        ("power", ctypes.c_void_p),
        ("com", ctypes.c_void_p),
        ("failed", ctypes.c_void_p),
        ("ctrl_out", ctypes.c_void_p),
    ]


class FramesArgs(ctypes.Structure):
    _fields_ = [
        ("n_frames", ctypes.c_int),
        ("state_in", ctypes.c_void_p),
        ("qpos32", ctypes.c_void_p),
        ("qvel32", ctypes.c_void_p),
        ("ctrl", ctypes.c_void_p),
        ("state_out", ctypes.c_void_p),
        ("qpos_out", ctypes.c_void_p),
        ("qvel_out", ctypes.c_void_p),
        ("n_fields", ctypes.c_int),
        ("field_off", ctypes.c_void_p),
        ("field_size", ctypes.c_void_p),
        ("field_out", ctypes.c_void_p),
        ("failed", ctypes.c_void_p),
        ("ctrl_out", ctypes.c_void_p),
    ]


#: mjData fields :func:`frames_step` can return (index = the kernel's ``frame_field`` switch).
FRAME_FIELDS = ("cinert", "cvel", "qfrc_actuator", "cfrc_ext", "xpos", "xquat", "geom_xpos", "subtree_com",
                "actuator_force", "qacc")


def frames_step(worlds: Worlds, data: CData, ctrl, n_frames: int, fields: tuple[str, ...]):
    """``n_frames`` C ``mj_step`` calls per world with the fixed control ``ctrl``; traceable and vmappable.

    Returns the new :class:`CData` (``subtree_com`` of the state before the last step, as after
    ``mjx.step``), the float32 ``fields`` of ``mjData`` after the last step (a dict) and a failure flag.
    """
    m = worlds.model
    sizes = {f: int(np.prod(getattr(_template(m), f).shape)) for f in fields}
    shapes = {
        "raw": jax.ShapeDtypeStruct((2 * worlds.nstate,), jnp.uint32),
        "qpos": jax.ShapeDtypeStruct((worlds.nq,), jnp.float32),
        "qvel": jax.ShapeDtypeStruct((worlds.nv,), jnp.float32),
        "failed": jax.ShapeDtypeStruct((), jnp.float32),
        "ctrl": jax.ShapeDtypeStruct((worlds.nu,), jnp.float32),
    }
    for f in fields:
        shapes[f] = jax.ShapeDtypeStruct(getattr(_template(m), f).shape, jnp.float32)
    want = tuple(dict.fromkeys(fields + ("subtree_com",)))
    for f in want:
        shapes.setdefault(f, jax.ShapeDtypeStruct(getattr(_template(m), f).shape, jnp.float32))
        sizes.setdefault(f, int(np.prod(getattr(_template(m), f).shape)))
    idx = np.asarray([FRAME_FIELDS.index(f) for f in want], np.int64)
    size_arr = np.asarray([sizes[f] for f in want], np.int32)

    def run(nsim, raw, qpos, qvel, u):
        h = worlds.handle(nsim)
        state_in = flat_host(raw, np.uint32, nsim, 2 * worlds.nstate).view(np.float64)
        out = {
            "raw": np.empty((nsim, 2 * worlds.nstate), np.uint32),
            "qpos": np.empty((nsim, worlds.nq), np.float32),
            "qvel": np.empty((nsim, worlds.nv), np.float32),
            "failed": np.zeros((nsim,), np.float32),
            "ctrl": np.empty((nsim, worlds.nu), np.float32),
        }
        bufs = [np.empty((nsim, sizes[f]), np.float32) for f in want]
        ptrs = (ctypes.c_void_p * len(bufs))(*[b.ctypes.data for b in bufs])
        a = FramesArgs()
        a.n_frames = n_frames
        keep = [state_in, flat_host(qpos, np.float32, nsim, worlds.nq),
                flat_host(qvel, np.float32, nsim, worlds.nv), flat_host(u, np.float32, nsim, worlds.nu)]
        a.state_in, a.qpos32, a.qvel32, a.ctrl = (_ptr(k) for k in keep)
        a.state_out = _ptr(out["raw"].view(np.float64))
        a.qpos_out, a.qvel_out, a.failed = _ptr(out["qpos"]), _ptr(out["qvel"]), _ptr(out["failed"])
        a.ctrl_out = _ptr(out["ctrl"])
        a.n_fields = len(want)
        a.field_off, a.field_size, a.field_out = _ptr(idx), _ptr(size_arr), ctypes.cast(ptrs, ctypes.c_void_p)
        with h.lock:
            h.lib.cp_frames_step(h.ptr, ctypes.byref(a))
        bad = out["failed"] > 0  # MuJoCo raised in the world (outputs not written): a NaN failure
        out["qpos"][bad], out["qvel"][bad] = np.nan, np.nan
        for f, b in zip(want, bufs):
            out[f] = b
        return out

    res = host_call(run, shapes, data.raw, data.qpos, data.qvel, jnp.asarray(ctrl, jnp.float32))
    new = CData(raw=res["raw"], qpos=res["qpos"], qvel=res["qvel"], subtree_com=res["subtree_com"], ctrl=res["ctrl"])
    return new, {f: res[f] for f in fields}, res["failed"]


_templates: dict = {}


def _template(m):
    import mujoco

    key = id(m)
    if key not in _templates:
        _templates[key] = (m, mujoco.MjData(m))
    return _templates[key][1]
