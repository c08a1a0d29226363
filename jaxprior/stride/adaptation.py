"""Base-policy adaptation of thesis Table 4.2 / Fig. 4.4: Aim + Run, then Aim + Crouch and Aim + Walk.

The thesis trains a base controller on *Aim + Run* (run along a target heading while facing a target
direction, §4.5.1 and Table 4.2) and then adapts it, separately, to *Aim + Crouch* and *Aim + Walk*,
counting the epochs each method needs to reach the success threshold. Its baseline is Composite Motion
(Xu et al. 2023a), a multi-policy controller with one discriminator per body part. On the same harness as
Fig. 4.5 (:mod:`jaxprior.stride.curriculum`) we compare the methods of ``cfg.methods``:

* ``stride``: the base slice is frozen, a new slice + decoder grows for the target (Alg. 4.1);
* ``composite_motion``: Composite Motion (:mod:`jaxprior.stride.composite`): the base trained by CM from
  scratch, each target by a new cooperative policy over the base frozen as its meta policy (CM's
  incremental learning), with one discriminator per body part and the multi-objective update;
* ``finetune``: the continuous-latent MLP policy of the base, fine-tuned on the target;
* ``amp_scratch``: the target learnt from scratch (no transfer: the reference for "what transfer buys").

Every method has the same budget (``max_updates``) and success test (:func:`jaxprior.stride.curriculum.success_step`).

Each target is a *branch*: a copy of the finished base behaviour (``01_<base>/``, its policy and
discriminator checkpoints and result) followed by the target as behaviour 2, run by
:func:`jaxprior.stride.curriculum.run_curriculum` with ``resume=True``, which reloads the finished base and
trains only the target. So the base is trained once per method and both targets start from the same
parameters. Speed-up per target = baseline epochs ÷ STRIDE epochs, censored when either run hit the cap.

Layout under ``out_dir``: ``base/<method>/01_<base>/``, ``to_<target>/<method>/{01_<base>,02_<target>}/``,
``table42.csv``, ``table42.json``, ``report.md`` (:func:`jaxprior.stride.report.write_adapt_report`),
``adaptation_curves.png`` (Fig. 4.4: style reward, task reward and
episode length per PPO iteration of each target, per method, with the success thresholds).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import shutil
import time
from typing import Optional, Sequence

import numpy as np

from jaxprior.core import config as cfglib
from jaxprior.core.reporting import read_metrics
from jaxprior.stride import analysis
from jaxprior.stride import curriculum
from jaxprior.stride.motion.gaits import canonical_behaviour

#: Table 4.2's base task and the two adaptation targets (our behaviour names).
BASE: str = "Run"
TARGETS: tuple[str, ...] = ("Crouch-Walk", "Walk")
#: Table 4.2's row labels.
ROW_LABELS = {"Run": "Aim + Run", "Crouch-Walk": "Aim + Crouch", "Walk": "Aim + Walk"}


def adaptation_config(cfg: curriculum.CurriculumConfig, base: str = BASE, targets: Sequence[str] = TARGETS) -> curriculum.CurriculumConfig:
    """``cfg`` checked and set up for the adaptation: an *aim* task (``heading_aim`` unless ``cfg`` already
    names ``location_aim``; the toy env has no aim variant and keeps its task), room for two slices, and
    ``behaviours = (base, first target)`` (the branches swap the target in)."""
    base = canonical_behaviour(base)
    targets = tuple(canonical_behaviour(t) for t in targets)
    if not targets:
        raise cfglib.ConfigError("adaptation: expected at least one target behaviour, got ()")
    if base in targets:
        raise cfglib.ConfigError(f"adaptation: the base {base!r} cannot also be a target ({targets})")
    changes = {}
    if cfg.env == "humanoid" and not cfg.task_env.task.endswith("_aim"):
        changes["task_env"] = dataclasses.replace(cfg.task_env, task="heading_aim")
    if cfg.stride.max_behaviours < 2:
        changes["stride"] = dataclasses.replace(cfg.stride, max_behaviours=2)
    return dataclasses.replace(cfg, behaviours=(base, targets[0]), **changes)


def _branch(cfg: curriculum.CurriculumConfig, base: str, target: str) -> curriculum.CurriculumConfig:
    return dataclasses.replace(cfg, behaviours=(base, target))


def _copy_base(src: pathlib.Path, dst: pathlib.Path) -> None:
    """Copy the finished base behaviour dir into a branch (once; a half-copied dir is replaced)."""
    if (dst / "result.json").exists():
        return
    if dst.exists():
        shutil.rmtree(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copytree(src, dst)


def _curve(run_dir: pathlib.Path) -> dict:
    rows = read_metrics(run_dir / "metrics.jsonl") if (run_dir / "metrics.jsonl").exists() else []
    return {
        "step": [int(r["step"]) for r in rows],
        "style": [float(r.get("amp/style_reward", np.nan)) for r in rows],
        "task": [float(r.get("amp/task_reward", np.nan)) for r in rows],
        "episode_length": [float(r.get("episode_length", np.nan)) for r in rows],
    }


def adaptation_table(base_results: dict, target_results: dict, base: str, targets: Sequence[str],
                     min_updates: int = 0) -> list[dict]:
    """Rows of Table 4.2: per task the epochs to threshold of every method, reached flags and the speed-up
    of STRIDE against each baseline (baseline ÷ STRIDE; ``censored`` when either run hit the cap, the ratio
    is then a bound, not a measurement). ``{m}_floored`` marks a run that passed at the first iteration
    the success test allows (``min_updates``): its epochs are an upper bound on the true time, so a
    speed-up involving it is a bound too. ``base_results[m]`` / ``target_results[t][m]`` are the
    per-behaviour result dicts of :func:`run_curriculum`."""
    methods = list(base_results)
    rows = []
    for task, res_by_m, from_ in [(base, base_results, "")] + [(t, target_results[t], base) for t in targets]:
        row = {"task": ROW_LABELS.get(task, f"Aim + {task}"), "behaviour": task, "base_policy": from_}
        for m in methods:
            r = res_by_m[m]
            row[f"{m}_epochs"] = int(r["epochs_to_threshold"])
            row[f"{m}_reached"] = bool(r["reached"])
            row[f"{m}_floored"] = bool(r["reached"]) and int(r["epochs_to_threshold"]) <= min_updates
        if "stride" in methods:
            for m in methods:
                if m == "stride":
                    continue
                row[f"speedup_vs_{m}"] = row[f"{m}_epochs"] / max(1, row["stride_epochs"])
                row[f"censored_vs_{m}"] = not (row[f"{m}_reached"] and row["stride_reached"])
        rows.append(row)
    return rows


def _plot_curves(curves: dict, path: pathlib.Path, targets: Sequence[str], cfg: Optional[curriculum.CurriculumConfig] = None) -> None:
    """Fig. 4.4: per target, style reward, task reward and episode length per PPO iteration of every
    method, with the success thresholds in use (dashed) when ``cfg`` is given."""
    keys = ("style", "task", "episode_length")
    lines = {}
    if cfg is not None:
        lines = {"style": cfg.style_threshold, "task": cfg.task_threshold,
                 "episode_length": cfg.survival_threshold * cfg.ppo.episode_length}
    fig = analysis.figure(4.2 * len(targets), 2.8 * len(keys), layout=None)
    for k, t in enumerate(targets):
        for row, key in enumerate(keys):
            ax = fig.add_subplot(len(keys), len(targets), row * len(targets) + k + 1)
            for m, c in curves[t].items():
                ax.plot(c["step"], c.get(key, []), label=m)
            if lines.get(key, 0) > 0:
                ax.axhline(lines[key], ls="--", c="k", lw=1)
            label = key.replace("_", " ") if key == "episode_length" else f"{key} reward"
            ax.set_title(f"{ROW_LABELS.get(t, t)} from the base: {label}", fontsize=9)
            ax.set_xlabel("PPO iteration (epoch)")
            ax.set_ylabel(f"mean {label}")
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def run_adaptation(
    cfg: curriculum.CurriculumConfig,
    out_dir,
    *,
    base: str = BASE,
    targets: Sequence[str] = TARGETS,
    resume: bool = False,
    show_progress: bool = True,
    resume_step: Optional[int] = None,
    preset: Optional[str] = None,
) -> dict:
    """Train the base once per method of ``cfg.methods``, adapt it to every target, write Table 4.2 and
    Fig. 4.4 into ``out_dir`` and return ``{"rows", "base", "targets", "curves", "frozen_check", "wall_s"}``.

    ``cfg`` goes through :func:`adaptation_config` (aim task, two slices). ``resume=True`` continues an
    interrupted run (finished base and branches are reloaded, an unfinished one resumes from its
    checkpoint); without it an ``out_dir`` holding a table is refused. ``resume_step`` (implies ``resume``): the
    unfinished behaviour holding that checkpoint resumes from it (:func:`jaxprior.core.driver.runs_holding_step`).
    """
    out = pathlib.Path(out_dir)
    if resume_step is not None:
        from jaxprior.core.driver import runs_holding_step

        resume = True
        runs_holding_step(curriculum.unfinished_runs(out), resume_step)
    cfg = adaptation_config(cfg, base, targets)
    base, targets = cfg.behaviours[0], tuple(canonical_behaviour(t) for t in targets)
    # What the run started with, as JSON: finished behaviours are reloaded without a config check of their
    # own, so a resume must match it.
    record = json.loads(json.dumps({"curriculum": cfglib.to_dict(cfg), "base": base, "targets": list(targets)},
                                   default=curriculum.json_default))
    started = out / "adaptation_config.json"
    if not resume and (started.exists() or (out / "base").exists() or any(out.glob("to_*"))):
        raise FileExistsError(f"{out} already holds an adaptation run; pass resume=True (--resume) or another out dir")
    if resume and started.exists():
        old = json.loads(started.read_text())
        # the one resume rule (its inert keys, e.g. the device count, may change: jaxprior.core.config.compatible)
        lines = cfglib.differences(old["curriculum"], cfg)
        if lines or (old["base"], old["targets"]) != (record["base"], record["targets"]):
            raise ValueError(f"{out}: cannot resume with another config than the run started with (differing "
                             f"curriculum keys: {'; '.join(lines[:10]) or 'none'}; base/targets then {old['base']}/"
                             f"{old['targets']}, now {base}/{list(targets)}); use another out dir")
    setup = curriculum.CurriculumSetup(cfg)  # one set of envs / compiled PPOs for the base and every branch
    out.mkdir(parents=True, exist_ok=True)
    started.write_text(json.dumps(record, indent=1) + "\n")
    t0 = time.perf_counter()
    base_cfg = dataclasses.replace(cfg, behaviours=(base,))
    base_res, tgt_res, curves, frozen = {}, {t: {} for t in targets}, {t: {} for t in targets}, {}
    slug_b = curriculum.behaviour_dir(0, base)
    for m in cfg.methods:
        r = curriculum.run_curriculum(base_cfg, out / "base", m, resume=True, show_progress=show_progress, setup=setup,
                             resume_step=resume_step)
        base_res[m] = r["behaviours"][0]
        for t in targets:
            branch = out / f"to_{curriculum.behaviour_slug(t)}"
            _copy_base(out / "base" / m / slug_b, branch / m / slug_b)
            rb = curriculum.run_curriculum(_branch(cfg, base, t), branch, m, resume=True, show_progress=show_progress,
                                  setup=setup, resume_step=resume_step)
            tgt_res[t][m] = rb["behaviours"][1]
            curves[t][m] = _curve(branch / m / curriculum.behaviour_dir(1, t))
            if m == "stride":
                frozen[t] = rb["behaviours"][1].get("frozen_check")
    rows = adaptation_table(base_res, tgt_res, base, targets, cfg.min_updates)
    analysis.write_records_csv(out / "table42.csv", rows)
    _plot_curves(curves, out / "adaptation_curves.png", targets, cfg)
    summary = {
        "rows": rows,
        "base": base,
        "targets": list(targets),
        "task": cfg.task_env.task if cfg.env == "humanoid" else "toy",
        "methods": list(cfg.methods),
        "max_updates": cfg.max_updates,
        "curves": curves,
        "frozen_check": frozen,
        "wall_s": time.perf_counter() - t0,
        "curriculum": cfglib.to_dict(cfg),
    }
    (out / "table42.json").write_text(json.dumps(summary, indent=1, default=curriculum.json_default) + "\n")
    from jaxprior.stride.report import write_adapt_report

    write_adapt_report(out, summary, format_table(rows), preset)
    return summary


def format_table(rows: Sequence[dict], methods: Optional[Sequence[str]] = None) -> str:
    """Table 4.2 as Markdown (epochs to threshold; ``>N`` where the cap was hit, ``≤N`` where the run
    passed at the first allowed iteration)."""
    methods = list(methods or [k[: -len("_epochs")] for k in rows[0] if k.endswith("_epochs")])
    head = "| task | base policy | " + " | ".join(f"{m} epochs" for m in methods) + " |"
    lines = [head, "|" + "---|" * (2 + len(methods))]
    for r in rows:
        cells = [(f">{r[f'{m}_epochs']}" if not r[f"{m}_reached"] else
                  f"≤{r[f'{m}_epochs']}" if r.get(f"{m}_floored") else f"{r[f'{m}_epochs']}") for m in methods]
        lines.append(f"| {r['task']} | {r['base_policy'] or '—'} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
