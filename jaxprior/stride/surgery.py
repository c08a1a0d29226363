"""Codeword surgery on a trained STRIDE policy checkpoint (thesis §4.6.3: codewords "can be inspected—or
even swapped—without retraining ... human-in-the-loop editing ... by codeword surgery").

A *policy checkpoint* is the ``policy/`` directory :func:`jaxprior.stride.curriculum.run_curriculum` writes
after each behaviour: a :class:`jaxprior.core.checkpoint.Checkpointer` root holding ``{"params",
"obs_stats"}`` with metadata ``kind = POLICY_KIND``, ``stride`` (the StrideConfig as a dict), ``behaviour``
``k`` and ``behaviours`` (names of slices ``0..k-1``), plus the sidecar ``code_names.json`` (global code
index → name) that lives inside the same directory, so copying the directory carries the names.

Operations (every one writes a NEW checkpoint directory; the input is only read):

* **disable** code ``c``: :func:`jaxprior.stride.policy.set_code_enabled` — it can never be selected again
  by any behaviour (the union query and the per-slice query skip disabled codes). Refused when it would
  leave a behaviour with nothing to select.
* **rename** code ``c`` to a name: stored in ``code_names.json``; :func:`trace_records` shows it.
* **swap** codes ``a`` and ``b``: their rows of every per-code array of the codebook (vector, EMA count and
  sum, usage, enabled/active/frozen flags) and their names are exchanged, so the same vector is selected
  for the same input (now under the other index) and the actions are unchanged. Only codes of the same
  slice can be swapped (our restriction: slices stay contiguous ranges, which the per-slice index of the
  skill trace relies on).

Order of application: swaps, then disables, then renames; disable/rename indices refer to the codebook
after the swaps.
"""

from __future__ import annotations

import json
import pathlib
import shutil
from typing import Any, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxprior.core import config as cfglib
from jaxprior.core import rl
from jaxprior.core.checkpoint import CheckpointError, Checkpointer
from jaxprior.stride import analysis
from jaxprior.stride.policy import StrideConfig, StridePolicy, codebook_from_params, codebook_to_params, set_code_enabled

__all__ = [
    "POLICY_KIND",
    "NAMES_FILE",
    "save_policy",
    "load_policy",
    "PolicyCheckpoint",
    "disable_codes",
    "rename_codes",
    "swap_codes",
    "apply_surgery",
    "trace_records",
]

POLICY_KIND = "jaxprior-stride-policy/1"
NAMES_FILE = "code_names.json"
_NAMES_FORMAT = "jaxprior-stride-code-names/1"
_PER_CODE = ("codes", "ema_count", "ema_sum", "slice_id", "usage", "active", "frozen", "enabled")


class PolicyCheckpoint:
    """A loaded STRIDE policy checkpoint: ``config``, ``behaviour`` k, ``params``, ``obs_stats``,
    ``metadata``, ``names`` (``{code: name}``), ``step`` and the :class:`StridePolicy` ``policy``."""

    def __init__(self, config, behaviour, params, obs_stats, metadata, names, step):
        self.config: StrideConfig = config
        self.behaviour: int = behaviour
        self.params = params
        self.obs_stats = obs_stats
        self.metadata: dict = metadata
        self.names: dict[int, str] = names
        self.step: int = step
        self.policy = StridePolicy(config, behaviour)

    @property
    def behaviours(self) -> list[str]:
        return list(self.metadata.get("behaviours", [f"behaviour_{j + 1}" for j in range(self.behaviour)]))

    def codebook(self):
        return codebook_from_params(self.params["codebook"], self.config)


def save_policy(
    directory, params: dict, obs_stats, config: StrideConfig, behaviour: int, *, step: int = 0,
    behaviours: Optional[Sequence[str]] = None, names: Optional[dict] = None, extra: Optional[dict] = None,
) -> pathlib.Path:
    """Write a policy checkpoint (format in the module docstring) into a new or empty ``directory``."""
    d = pathlib.Path(directory)
    if d.exists() and any(d.iterdir()):
        raise FileExistsError(f"save_policy: {d} exists and is not empty; choose a new output directory")
    meta = dict(extra or {})
    meta.update({
        "kind": POLICY_KIND,
        "stride": cfglib.to_dict(config),
        "behaviour": int(behaviour),
        "behaviours": list(behaviours) if behaviours is not None else [f"behaviour_{j + 1}" for j in range(behaviour)],
    })
    with Checkpointer(d, max_to_keep=1) as ck:
        ck.save(int(step), {"params": params, "obs_stats": obs_stats}, metadata=meta)
    _write_names(d, names or {})
    return d


def _write_names(d: pathlib.Path, names: dict) -> None:
    body = {"format": _NAMES_FORMAT, "names": {str(int(k)): str(v) for k, v in sorted(names.items())}}
    (d / NAMES_FILE).write_text(json.dumps(body, indent=2) + "\n")


def _read_names(d: pathlib.Path) -> dict[int, str]:
    p = d / NAMES_FILE
    if not p.exists():
        return {}
    try:
        body = json.loads(p.read_text())
        if body.get("format") != _NAMES_FORMAT or not isinstance(body.get("names"), dict):
            raise ValueError(f"expected format {_NAMES_FORMAT!r} with a 'names' object")
        return {int(k): str(v) for k, v in body["names"].items()}
    except (ValueError, TypeError, AttributeError) as err:
        raise ValueError(f"{p}: corrupt code-name sidecar ({err})") from err


def load_policy(directory) -> PolicyCheckpoint:
    """Load a STRIDE policy checkpoint; clear errors for a missing directory, a checkpoint of another kind
    and damaged files (:class:`jaxprior.core.checkpoint.CorruptCheckpointError`)."""
    d = pathlib.Path(directory)
    if not d.is_dir():
        raise FileNotFoundError(f"no STRIDE policy checkpoint directory at {d}")
    ck = Checkpointer(d, create=False, max_to_keep=None)
    try:
        if ck.latest_step() is None:
            raise FileNotFoundError(f"{d} holds no checkpoint step (expected a policy/ directory of a STRIDE run)")
        meta = ck.restore_metadata()
        user = meta.get("user", meta)
        kind = user.get("kind")
        if kind != POLICY_KIND:
            raise ValueError(f"{d} is not a STRIDE policy checkpoint (metadata kind {kind!r}, expected {POLICY_KIND!r})")
        try:
            config = cfglib.from_dict(StrideConfig, user["stride"])
            k = int(user["behaviour"])
        except (KeyError, TypeError, cfglib.ConfigError) as err:
            raise ValueError(f"{d}: metadata 'stride'/'behaviour' missing or invalid ({err})") from err
        policy = StridePolicy(config, k)
        target = {
            "params": jax.eval_shape(lambda key: policy.init(key, config.observation_size), jax.random.PRNGKey(0)),
            "obs_stats": jax.eval_shape(lambda: rl.running_stats_init((config.observation_size,))),
        }
        tree, _ = ck.restore(target)
        step = int(ck.latest_step())
    finally:
        ck.close()
    return PolicyCheckpoint(config, k, tree["params"], tree["obs_stats"], user, _read_names(d), step)


def _user_meta(meta: dict) -> dict:
    return {k: v for k, v in meta.items() if k not in ("step", "saved_at", "versions", "checkpoint_path")}


def _check_code(ckpt: PolicyCheckpoint, code: Any, what: str) -> int:
    cb = ckpt.codebook()
    sid = np.asarray(cb.slice_id)
    allocated = np.nonzero(sid >= 0)[0]
    try:
        c = int(code)
        if str(code).strip() != str(c) and not isinstance(code, (int, np.integer)):
            raise ValueError
    except (TypeError, ValueError):
        raise ValueError(f"{what}: code id must be an integer, got {code!r}") from None
    if not 0 <= c < sid.shape[0] or sid[c] < 0:
        raise ValueError(
            f"{what}: unknown code id {c}; this checkpoint has {allocated.size} allocated codes "
            f"(ids {int(allocated.min()) if allocated.size else 0}..{int(allocated.max()) if allocated.size else -1}, "
            f"{ckpt.config.codes_per_behaviour} per slice, {ckpt.behaviour} slices)"
        )
    return c


def disable_codes(ckpt: PolicyCheckpoint, codes: Sequence[int]) -> PolicyCheckpoint:
    """Disable codes (never selectable afterwards); refuses to leave a behaviour without a selectable code."""
    idx = [_check_code(ckpt, c, "disable") for c in codes]
    if not idx:
        return ckpt
    params = set_code_enabled(ckpt.params, ckpt.config, jnp.asarray(idx, jnp.int32), False)
    cb = codebook_from_params(params["codebook"], ckpt.config)
    sid, en = np.asarray(cb.slice_id), np.asarray(cb.enabled)
    for j in range(ckpt.behaviour):
        ok = en[sid == j].any() if ckpt.config.query == "per_slice" else en[(sid >= 0) & (sid <= j)].any()
        if not ok:
            raise ValueError(
                f"disable: disabling {idx} leaves behaviour {j + 1} ({ckpt.behaviours[j]}) with no selectable code"
            )
    return PolicyCheckpoint(ckpt.config, ckpt.behaviour, params, ckpt.obs_stats, ckpt.metadata, dict(ckpt.names), ckpt.step)


def rename_codes(ckpt: PolicyCheckpoint, renames: Sequence[tuple[int, str]]) -> PolicyCheckpoint:
    """Give codes human-readable names (stored in the ``code_names.json`` sidecar)."""
    names = dict(ckpt.names)
    for code, name in renames:
        c = _check_code(ckpt, code, "rename")
        if not str(name).strip():
            raise ValueError(f"rename: name of code {c} must be non-empty, got {name!r}")
        names[c] = str(name)
    return PolicyCheckpoint(ckpt.config, ckpt.behaviour, ckpt.params, ckpt.obs_stats, ckpt.metadata, names, ckpt.step)


def swap_codes(ckpt: PolicyCheckpoint, a: int, b: int) -> PolicyCheckpoint:
    """Exchange codes ``a`` and ``b`` of one slice: every per-code row and their names (module docstring)."""
    a, b = _check_code(ckpt, a, "swap"), _check_code(ckpt, b, "swap")
    cb = ckpt.codebook()
    sid = np.asarray(cb.slice_id)
    if sid[a] != sid[b]:
        raise ValueError(f"swap: codes {a} (slice {sid[a]}) and {b} (slice {sid[b]}) must belong to the same slice")
    perm = np.arange(sid.shape[0])
    perm[a], perm[b] = b, a
    new = cb.replace(**{f: jnp.asarray(getattr(cb, f))[perm] for f in _PER_CODE})
    params = {**ckpt.params, "codebook": codebook_to_params(new)}
    names = dict(ckpt.names)
    na, nb = names.pop(a, None), names.pop(b, None)
    if na is not None:
        names[b] = na
    if nb is not None:
        names[a] = nb
    return PolicyCheckpoint(ckpt.config, ckpt.behaviour, params, ckpt.obs_stats, ckpt.metadata, names, ckpt.step)


def apply_surgery(
    checkpoint, out, *, disable: Sequence[int] = (), rename: Sequence[tuple[int, str]] = (),
    swap: Sequence[tuple[int, int]] = (),
) -> pathlib.Path:
    """Load ``checkpoint``, apply swaps, disables and renames (in that order), write the NEW checkpoint ``out``.

    ``out`` must not exist (or be empty) and must differ from the input; on any error nothing is left there.
    The operations are appended to the metadata under ``surgery``.
    """
    src, dst = pathlib.Path(checkpoint).absolute(), pathlib.Path(out).absolute()
    if src == dst or src in dst.parents:
        raise ValueError(f"--out {dst} must be a new directory outside the input checkpoint {src}")
    if dst.exists() and any(dst.iterdir()):
        raise FileExistsError(f"--out {dst} exists and is not empty; surgery never overwrites")
    ck = load_policy(src)
    for a, b in swap:
        ck = swap_codes(ck, a, b)
    ck = disable_codes(ck, list(disable))
    ck = rename_codes(ck, list(rename))
    meta = _user_meta(ck.metadata)
    log = list(meta.get("surgery", []))
    log.append({"source": str(src), "swap": [list(map(int, s)) for s in swap], "disable": [int(c) for c in disable],
                "rename": [[int(c), str(n)] for c, n in rename]})
    meta["surgery"] = log
    created = not dst.exists()
    try:
        save_policy(dst, ck.params, ck.obs_stats, ck.config, ck.behaviour, step=ck.step,
                    behaviours=ck.behaviours, names=ck.names, extra=meta)
    except (CheckpointError, OSError):
        if created and dst.exists():
            shutil.rmtree(dst)
        raise
    return dst


def code_name_map(ckpt: PolicyCheckpoint) -> dict[int, str]:
    """Name of every allocated code: the sidecar's, else ``"{behaviour}/{local index}"``."""
    cb = ckpt.codebook()
    sid = np.asarray(cb.slice_id)
    out = {}
    names = ckpt.behaviours
    for j in range(int(sid.max()) + 1 if (sid >= 0).any() else 0):
        rows = np.nonzero(sid == j)[0]
        for local, c in enumerate(rows):
            label = names[j] if j < len(names) else f"s{j}"
            out[int(c)] = ckpt.names.get(int(c), f"{label}/{local}")
    return out


def trace_records(ckpt: PolicyCheckpoint, obs, *, behaviour: Optional[int] = None, world: int = 0) -> tuple[list[dict], dict]:
    """Skill trace (§4.6.3) of raw observations ``obs`` (``(T, obs)`` or ``(T, B, obs)``) under behaviour
    ``behaviour`` (default the checkpoint's ``k``): observations are normalised with the stored statistics,
    code names come from the sidecar. Returns ``(records, policy_trace output)``."""
    k = ckpt.behaviour if behaviour is None else int(behaviour)
    if not 1 <= k <= ckpt.behaviour:
        raise ValueError(f"trace: behaviour must be in [1, {ckpt.behaviour}] for this checkpoint, got {k}")
    policy = StridePolicy(ckpt.config, k)
    tr = policy.policy_trace(ckpt.params, rl.normalize(ckpt.obs_stats, jnp.asarray(obs, jnp.float32)))
    tr = {key: np.asarray(v) for key, v in jax.device_get(tr).items()}
    return analysis.skill_trace(tr, code_name_map(ckpt), world=world), tr
