"""The STRIDE pipeline (thesis ch. 4) as functions of a config; :mod:`jaxprior.stride.cli` is its command line.

* :func:`train`: the continual curriculum of every method of a :class:`~jaxprior.stride.curriculum.CurriculumConfig`
  (:func:`jaxprior.stride.curriculum.run_curriculum` per method), then Fig. 4.5 speed-up, forgetting table,
  Fig. 4.6 reuse matrix, skill trace, codeword usage and training curves (:mod:`jaxprior.stride.analysis`)
  into a run directory; :func:`ordered` switches the curriculum order.
* :func:`adapt`: the base-policy adaptation of Table 4.2 / Fig. 4.4 (:mod:`jaxprior.stride.adaptation`).
* :func:`surgery`: codeword surgery (:mod:`jaxprior.stride.surgery`) on a ``policy/`` checkpoint.
* :func:`trace`: the skill trace of a checkpoint's policy for one behaviour, rolled out in its env
  (:func:`rollout_obs`), as CSV and PNG.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
from typing import Optional, Sequence

import jax
import numpy as np

from jaxprior.core import config as cfglib
from jaxprior.core.driver import runs_holding_step
from jaxprior.core.reporting import read_metrics
from jaxprior.core.rollout import policy_rollout
from jaxprior.stride import adaptation
from jaxprior.stride import analysis
from jaxprior.stride import curriculum
from jaxprior.stride import surgery as codeword_surgery
from jaxprior.stride.motion.gaits import canonical_behaviour
from jaxprior.stride.policy import StridePolicy, codebook_from_params
from jaxprior.stride.report import write_train_report

#: ``--order`` → curriculum order (§4.5.1 Order 1, root Run; our reading of §4.6.1.1's Order 2, root Walk).
ORDERS = {1: curriculum.ORDER_1, 2: curriculum.ORDER_2}


def ordered(cfg: curriculum.CurriculumConfig, order: int) -> curriculum.CurriculumConfig:
    """``cfg`` with its behaviours replaced by the first ``len(cfg.behaviours)`` of curriculum ``order`` (1 or 2)."""
    if order not in ORDERS:
        raise cfglib.ConfigError(f"curriculum order must be one of {sorted(ORDERS)}, got {order!r}")
    return dataclasses.replace(cfg, behaviours=tuple(ORDERS[order][: len(cfg.behaviours)]))


#: The success-test inputs drawn per PPO iteration by :func:`training_curves`.
CURVE_KEYS: tuple[str, ...] = ("amp/style_reward", "amp/task_reward", "episode_length")


def train(cfg: curriculum.CurriculumConfig, run_dir, *, resume: bool = False, show_progress: bool = True,
          resume_step: Optional[int] = None, preset: Optional[str] = None) -> dict:
    """Every method of ``cfg.methods`` on the curriculum (:func:`~jaxprior.stride.curriculum.run_curriculum`,
    one shared :class:`~jaxprior.stride.curriculum.CurriculumSetup`), then the comparison and the analyses in
    ``run_dir``:

    ``speedup.csv/png`` (Fig. 4.5), ``forgetting.csv/png``, and for STRIDE ``final_composer.csv`` (every
    behaviour through the final policy over all slots, beside its own figure), ``reuse_matrix.csv/png`` (all
    slices) and ``reuse_matrix_earlier.csv/png`` (only earlier slices, Fig. 4.6's columns) with row Gini
    coefficients and clustering order in ``reuse.json``, ``skill_trace.csv/png`` (last behaviour),
    ``usage_slices.csv/png``; ``curves.csv/png`` (:func:`training_curves`); ``summary.json``; ``report.md``
    (:func:`jaxprior.stride.report.write_train_report`; ``preset``: the preset's name it records).
    ``resume_step`` (implies ``resume``): the unfinished behaviour holding that checkpoint resumes from it.
    Returns the summary (also ``run_dir/summary.json``).
    """
    out = pathlib.Path(run_dir)
    if resume_step is not None:
        resume = True
        runs_holding_step(curriculum.unfinished_runs(out), resume_step)
    setup = curriculum.CurriculumSetup(cfg)  # before the directory: a device count it refuses leaves nothing behind
    out.mkdir(parents=True, exist_ok=True)
    names = [canonical_behaviour(b) for b in cfg.behaviours]
    t0 = time.perf_counter()
    results = {}
    for m in cfg.methods:
        results[m] = curriculum.run_curriculum(cfg, out, m, resume=resume, show_progress=show_progress, setup=setup,
                                               resume_step=resume_step)
    summary: dict = {"behaviours": names, "methods": list(cfg.methods)}
    speedup = analysis.speedup_table(results, names)
    analysis.write_records_csv(out / "speedup.csv", speedup)
    summary["speedup"] = speedup
    analysis.plot_speedup(speedup, names, list(results), out / "speedup.png")
    forgetting = [r for m in results for r in results[m]["forgetting"]]
    analysis.write_records_csv(out / "forgetting.csv", forgetting)
    analysis.plot_forgetting({m: results[m]["forgetting"] for m in results}, names, out / "forgetting.png")
    if "stride" in results:
        summary.update(_stride_analyses(cfg, setup, results["stride"], names, out))
    training_curves(cfg, out)
    summary["results"] = {m: results[m]["behaviours"] for m in results}
    summary["wall_s"] = time.perf_counter() - t0
    curriculum.write_json(out / "summary.json", summary)
    write_train_report(out, cfglib.to_dict(cfg), summary, preset)
    return summary


def _stride_analyses(cfg: curriculum.CurriculumConfig, setup: curriculum.CurriculumSetup, stride_run: dict,
                     names: Sequence[str], out: pathlib.Path) -> dict:
    """STRIDE's own outputs of :func:`train` (``final_composer.csv``, reuse matrices and ``reuse.json``, the skill trace of the last
    behaviour, codeword usage per slice); returns the summary entries they add."""
    found: dict = {
        "frozen_check": [r.get("frozen_check") for r in stride_run["behaviours"]],
        "active_slices": [r.get("active_slices") for r in stride_run["behaviours"]],
        "final_composer": stride_run["final_composer"],
    }
    analysis.write_records_csv(out / "final_composer.csv", stride_run["final_composer"])
    weights = [np.asarray(r["mean_weights"])[None] for r in stride_run["behaviours"]]
    reuse = analysis.reuse_summary(weights, names, setup.stride_config.max_behaviours, out)
    curriculum.write_json(out / "reuse.json", reuse)
    found["reuse"] = reuse
    if stride_run["traces"]:
        trace_arrays = stride_run["traces"][-1]["trace"]
        records = analysis.skill_trace({k: np.asarray(v) for k, v in trace_arrays.items()}, names, world=0)
        records = records[: cfg.trace_steps]
        analysis.write_records_csv(out / "skill_trace.csv", records)
        first_world = np.asarray(trace_arrays["weights"])[: cfg.trace_steps, 0, : len(names)]
        analysis.plot_skill_trace(records, out / "skill_trace.png", weights=first_world, slice_names=names)
        found["trace_segments"] = len(analysis.trace_segments(records))
    snapshots = stride_run["usage"]
    if snapshots["steps"]:
        codebook = codebook_from_params(stride_run["final_params"]["codebook"], setup.stride_config)
        usage = analysis.usage_over_training(snapshots["steps"], np.asarray(snapshots["usage"]),
                                             slice_ids=np.asarray(codebook.slice_id))
        slice_names = names[: usage["slice_fraction"].shape[1]]
        analysis.write_usage_csv(out / "usage_slices.csv", usage, by="slice", names=slice_names)
        analysis.plot_usage(usage, out / "usage_slices.png", by="slice", names=slice_names)
    return found


def training_curves(cfg: curriculum.CurriculumConfig, out_dir) -> list[dict]:
    """The success-test inputs per PPO iteration of every method and behaviour found under ``out_dir``
    (``<method>/<NN>_<behaviour>/metrics.jsonl``), written as ``curves.csv`` (long format: method,
    behaviour, step, env_steps and :data:`CURVE_KEYS`) and ``curves.png`` (:func:`jaxprior.stride.analysis.plot_training_curves`,
    with the thresholds of ``cfg`` drawn). Returns the rows."""
    out = pathlib.Path(out_dir)
    names = [canonical_behaviour(b) for b in cfg.behaviours]
    rows, series = [], {}
    for m in cfg.methods:
        for i, n in enumerate(names):
            path = out / m / curriculum.behaviour_dir(i, n) / "metrics.jsonl"
            if not path.exists():
                continue
            for r in read_metrics(path):
                rows.append({"method": m, "behaviour": n, "step": int(r["step"]),
                             "env_steps": r.get("env_steps", float("nan")),
                             **{k: r.get(k, float("nan")) for k in CURVE_KEYS}})
                series.setdefault((m, n), []).append(rows[-1])
    if not rows:
        raise FileNotFoundError(f"training_curves: no <method>/<NN>_<behaviour>/metrics.jsonl under {out}")
    analysis.write_records_csv(out / "curves.csv", rows)
    thresholds = {"amp/style_reward": cfg.style_threshold, "amp/task_reward": cfg.task_threshold,
                  "episode_length": cfg.survival_threshold * cfg.ppo.episode_length}
    analysis.plot_training_curves(series, names, cfg.methods, CURVE_KEYS, thresholds, cfg.min_updates,
                                  out / "curves.png")
    return rows


def frozen_failures(summary: dict) -> list:
    """The mismatches of every STRIDE behaviour whose earlier slots changed (empty: all frozen, as they must be)."""
    return [f["mismatches"] for f in summary.get("frozen_check") or [] if f and not f["ok"]]


def adapt(cfg: curriculum.CurriculumConfig, run_dir, *, base: str = adaptation.BASE, targets: Sequence[str] = adaptation.TARGETS,
          resume: bool = False, show_progress: bool = True, resume_step: Optional[int] = None,
          preset: Optional[str] = None) -> dict:
    """Table 4.2 / Fig. 4.4: train the ``base`` behaviour and adapt it to each of ``targets`` for every method
    (:func:`jaxprior.stride.adaptation.run_adaptation`); returns its summary."""
    return adaptation.run_adaptation(cfg, run_dir, base=base, targets=targets, resume=resume, show_progress=show_progress,
                             resume_step=resume_step, preset=preset)


def surgery(checkpoint, out, *, disable: Sequence[int] = (), rename: Sequence[tuple[int, str]] = (),
            swap: Sequence[tuple[int, int]] = ()) -> pathlib.Path:
    """Codeword surgery on the ``policy/`` checkpoint ``checkpoint``, written to the new directory ``out``
    (swaps, then disables, then renames; :func:`jaxprior.stride.surgery.apply_surgery`)."""
    return codeword_surgery.apply_surgery(checkpoint, out, disable=list(disable), rename=list(rename), swap=[tuple(s) for s in swap])


def rollout_obs(ckpt: codeword_surgery.PolicyCheckpoint, behaviour: int, steps: Optional[int] = None, seed: int = 0) -> jax.Array:
    """Raw observations ``(T, eval_envs, obs)`` of the checkpoint's deterministic policy for ``behaviour``
    (1-based slot) in its env, ``T = steps`` or the curriculum's ``trace_steps``
    (:func:`~jaxprior.core.rollout.policy_rollout`, auto-reset)."""
    from jaxprior.core import rl

    cfg = cfglib.from_dict(curriculum.CurriculumConfig, ckpt.metadata["curriculum"])
    setup = curriculum.CurriculumSetup(cfg)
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
    ck = codeword_surgery.load_policy(checkpoint)
    if not 1 <= behaviour <= ck.behaviour:
        raise ValueError(f"--behaviour must be in [1, {ck.behaviour}] for this checkpoint, got {behaviour}")
    if "curriculum" not in ck.metadata:
        raise ValueError(f"{checkpoint}: metadata has no 'curriculum' (not written by run_curriculum); cannot rebuild its env")
    recs, tr = codeword_surgery.trace_records(ck, rollout_obs(ck, behaviour, steps), behaviour=behaviour)
    out = pathlib.Path(out) if out is not None else default_trace_path(checkpoint, behaviour)
    csv_path, png_path = out.with_suffix(".csv"), out.with_suffix(".png")
    analysis.write_records_csv(csv_path, recs)
    analysis.plot_skill_trace(recs, png_path, weights=np.asarray(tr["weights"])[:, 0, : ck.behaviour],
                              slice_names=ck.behaviours)
    return {"records": recs, "segments": analysis.trace_segments(recs), "csv": csv_path, "png": png_path}
