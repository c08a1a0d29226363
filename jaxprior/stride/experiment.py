"""The STRIDE pipeline (thesis ch. 4) as functions of a config; :mod:`jaxprior.stride.cli` is its command line.

* :func:`train`: the continual curriculum of every method of a :class:`~jaxprior.stride.curriculum.CurriculumConfig`
  (:func:`jaxprior.stride.curriculum.run_experiment`: Fig. 4.5 speed-up, forgetting table, Fig. 4.6 reuse
  matrix, skill trace, codeword usage) into a run directory; :func:`ordered` switches the curriculum order.
* :func:`adapt`: the base-policy adaptation of Table 4.2 / Fig. 4.4 (:mod:`jaxprior.stride.adaptation`).
* :func:`surgery`: codeword surgery (:mod:`jaxprior.stride.surgery`) on a ``policy/`` checkpoint.
* :func:`trace`: the skill trace of a checkpoint's policy for one behaviour, rolled out in its env
  (:func:`rollout_obs`), as CSV and PNG.
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Optional, Sequence

import jax
import numpy as np

from jaxprior.core import config as cfglib
from jaxprior.core.rollout import policy_rollout
from jaxprior.stride import adaptation as A
from jaxprior.stride import analysis
from jaxprior.stride import curriculum as C
from jaxprior.stride import surgery as S
from jaxprior.stride.policy import StridePolicy

#: ``--order`` → curriculum order (§4.5.1 Order 1, root Run; our reading of §4.6.1.1's Order 2, root Walk).
ORDERS = {1: C.ORDER_1, 2: C.ORDER_2}


def ordered(cfg: C.CurriculumConfig, order: int) -> C.CurriculumConfig:
    """``cfg`` with its behaviours replaced by the first ``len(cfg.behaviours)`` of curriculum ``order`` (1 or 2)."""
    if order not in ORDERS:
        raise cfglib.ConfigError(f"curriculum order must be one of {sorted(ORDERS)}, got {order!r}")
    return dataclasses.replace(cfg, behaviours=tuple(ORDERS[order][: len(cfg.behaviours)]))


def train(cfg: C.CurriculumConfig, run_dir, *, resume: bool = False, show_progress: bool = True,
          resume_step: Optional[int] = None, preset: Optional[str] = None) -> dict:
    """Every method of ``cfg`` on its curriculum, then the comparisons and analyses, into ``run_dir``; returns
    the summary of :func:`~jaxprior.stride.curriculum.run_experiment` (also ``run_dir/summary.json``)."""
    return C.run_experiment(cfg, run_dir, resume=resume, show_progress=show_progress, resume_step=resume_step,
                            preset=preset)


def frozen_failures(summary: dict) -> list:
    """The mismatches of every STRIDE behaviour whose earlier slots changed (empty: all frozen, as they must be)."""
    return [f["mismatches"] for f in summary.get("frozen_check") or [] if f and not f["ok"]]


def adapt(cfg: C.CurriculumConfig, run_dir, *, base: str = A.BASE, targets: Sequence[str] = A.TARGETS,
          resume: bool = False, show_progress: bool = True, resume_step: Optional[int] = None,
          preset: Optional[str] = None) -> dict:
    """Table 4.2 / Fig. 4.4: train the ``base`` behaviour and adapt it to each of ``targets`` for every method
    (:func:`jaxprior.stride.adaptation.run_adaptation`); returns its summary."""
    return A.run_adaptation(cfg, run_dir, base=base, targets=targets, resume=resume, show_progress=show_progress,
                             resume_step=resume_step, preset=preset)


def surgery(checkpoint, out, *, disable: Sequence[int] = (), rename: Sequence[tuple[int, str]] = (),
            swap: Sequence[tuple[int, int]] = ()) -> pathlib.Path:
    """Codeword surgery on the ``policy/`` checkpoint ``checkpoint``, written to the new directory ``out``
    (swaps, then disables, then renames; :func:`jaxprior.stride.surgery.apply_surgery`)."""
    return S.apply_surgery(checkpoint, out, disable=list(disable), rename=list(rename), swap=[tuple(s) for s in swap])


def rollout_obs(ckpt: S.PolicyCheckpoint, behaviour: int, steps: Optional[int] = None, seed: int = 0) -> jax.Array:
    """Raw observations ``(T, eval_envs, obs)`` of the checkpoint's deterministic policy for ``behaviour``
    (1-based slot) in its env, ``T = steps`` or the curriculum's ``trace_steps``
    (:func:`~jaxprior.core.rollout.policy_rollout`, auto-reset)."""
    from jaxprior.core import rl

    cfg = cfglib.from_dict(C.CurriculumConfig, ckpt.metadata["curriculum"])
    setup = C.CurriculumSetup(cfg)
    env = setup.env(ckpt.behaviours[behaviour - 1])
    net = StridePolicy(ckpt.config, behaviour)

    @jax.jit
    def run(params, stats, key):
        def act(obs, _key):
            out = net.apply(params, rl.normalize(stats, obs))
            return out.dist.postprocess(out.dist.mode())

        return policy_rollout(act, env, key, num_envs=cfg.eval_envs, steps=steps or cfg.trace_steps,
                              episode_length=cfg.ppo.episode_length, emit=lambda obs, so: obs)["emitted"]

    return run(ckpt.params, ckpt.obs_stats, jax.random.PRNGKey(seed))


def default_trace_path(checkpoint, behaviour: int) -> pathlib.Path:
    """Where :func:`trace` writes without ``out``: ``skill_trace_b<behaviour>.csv`` next to the ``policy/``
    checkpoint, i.e. inside the behaviour's run directory."""
    return pathlib.Path(checkpoint).resolve().parent / f"skill_trace_b{behaviour}.csv"


def trace(checkpoint, behaviour: int, out=None, steps: Optional[int] = None) -> dict:
    """Roll the ``policy/`` checkpoint's policy for ``behaviour`` (1-based) out in its env (:func:`rollout_obs`,
    world 0) and write its skill trace as CSV and PNG next to each other at ``out`` (a ``.csv`` or ``.png``
    path; default :func:`default_trace_path`), named by the checkpoint's ``code_names.json``.

    Returns ``{"records", "segments", "csv", "png"}``. Raises ``ValueError`` for a behaviour outside the
    checkpoint's slots or a checkpoint without the curriculum config that rebuilds its env.
    """
    ck = S.load_policy(checkpoint)
    if not 1 <= behaviour <= ck.behaviour:
        raise ValueError(f"--behaviour must be in [1, {ck.behaviour}] for this checkpoint, got {behaviour}")
    if "curriculum" not in ck.metadata:
        raise ValueError(f"{checkpoint}: metadata has no 'curriculum' (not written by run_curriculum); cannot rebuild its env")
    recs, tr = S.trace_records(ck, rollout_obs(ck, behaviour, steps), behaviour=behaviour)
    out = pathlib.Path(out) if out is not None else default_trace_path(checkpoint, behaviour)
    csv_path, png_path = out.with_suffix(".csv"), out.with_suffix(".png")
    analysis.write_records_csv(csv_path, recs)
    analysis.plot_skill_trace(recs, png_path, weights=np.asarray(tr["weights"])[:, 0, : ck.behaviour],
                              slice_names=ck.behaviours)
    return {"records": recs, "segments": analysis.trace_segments(recs), "csv": csv_path, "png": png_path}
