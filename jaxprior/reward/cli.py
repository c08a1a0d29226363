"""``jaxprior reward VERB``: the command line of thesis chapter 2 (the reward prior from expert demonstrations).

Verbs (:data:`VERBS`): ``make-dataset`` simulates the operator population (:mod:`jaxprior.reward.operators`),
``train`` runs the whole chapter (:func:`jaxprior.reward.experiment.run`), ``fit-priors`` its priors stage alone
(:func:`jaxprior.reward.experiment.fit_priors`), ``score`` gives a recorded session
the trainee feedback of :mod:`jaxprior.reward.score_tool`, ``presets`` lists the named configs. The grammar and
the error path are those of :mod:`jaxprior.core.commands`: a bad input prints one line and exits with 2.
"""

from __future__ import annotations

import argparse
import inspect
import json
import pathlib
import textwrap
from typing import Any, Callable, Mapping, Sequence

from jaxprior.core import commands

PROG = "jaxprior reward"

#: verb -> one-line help.
VERBS: dict[str, str] = {
    "make-dataset": "simulate the operator population and write its sessions as a dataset directory (+ Fig. 2.6, 2.7)",
    "train": "dataset -> expert priors -> PPO with the four reward settings -> Table 2.6, Fig. 2.12, report",
    "fit-priors": "fit the expert priors alone on a dataset -> prior.npz (for `score`), separation with CIs, ROC/scatter",
    "score": "trainee feedback for one recorded session: per-step reward terms, learned score, mistakes, plot",
    "sweep": "many `train` runs from a JSON spec, one sub-run dir per cell, resumable; then the frontier report",
    "presets": "list the named presets of `reward train`",
}


def _make_dataset_args(p: argparse.ArgumentParser) -> None:
    from jaxprior.reward.dataset import MAX_STEPS

    p.add_argument("--out", required=True, help="dataset directory to write")
    p.add_argument("--operators", type=int, default=40, help="number of simulated operators (thesis: 40)")
    p.add_argument("--seed", type=int, default=0, help="population and simulation seed")
    p.add_argument("--max-steps", type=int, default=MAX_STEPS, help="longest session (48..2000)")
    p.add_argument("--calibration", choices=("thesis", "uncalibrated"), default="thesis",
                   help="operator population and engine: thesis (calibrated to Table 2.6's expert column, the "
                        "default) or uncalibrated (the earlier population)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--force", action="store_true", help="write into --out even if it already holds files")


def _score_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="a session CSV in the jaxprior dataset format")
    p.add_argument("--prior", default="runs/reward/prior.npz",
                   help="frozen expert prior (from `reward fit-priors` or `make train-reward`)")
    p.add_argument("--plot", default=None, help="PNG to write (an existing one only with --force; default: "
                   "feedback/SESSION.feedback.png beside the prior, never in the dataset, replaced on a rerun)")
    p.add_argument("--json", action="store_true", help="last line: the whole feedback as one JSON object")
    p.add_argument("--force", action="store_true", help="overwrite the plot if it already exists")


def _fit_priors_args(p: argparse.ArgumentParser, presets: Mapping[str, Callable[[], Any]]) -> None:
    p.add_argument("--dataset", default="runs/reward/dataset", help="dataset directory (from `make-dataset`; "
                   "default runs/reward/dataset)")
    p.add_argument("--out", default="runs/reward", help="directory for prior.npz, prior.json, separation.json and "
                   "the plots (default runs/reward, where `score` looks)")
    p.add_argument("--force", action="store_true", help="fit again over a prior already in --out")
    commands.add_run_args(p, presets, default_preset="cpu", run_dir=False)


def _help_config(args: argparse.Namespace, presets: Mapping[str, Callable[[], Any]], cfg) -> bool:
    """``--help-config``: the preset's docstring (what it keeps from the thesis and where it deviates), then
    every key with its value and doc."""
    if getattr(args, "help_config", False):
        items: list[str] = []  # the docstring's paragraphs and "- " bullets, each rewrapped to 100 columns
        for line in (inspect.getdoc(presets[args.preset]) or "").splitlines():
            if not line.strip() or line.startswith("- ") or not items or not items[-1]:
                items.append(line.strip())
            else:
                items[-1] += " " + line.strip()
        print(f"preset {args.preset}:")
        for item in items:
            print("\n".join(textwrap.wrap(item, 100, subsequent_indent="  " if item.startswith("- ") else "")))
        print()
    return commands.help_config(args, cfg)


def fit_priors(args: argparse.Namespace, presets: Mapping[str, Callable[[], Any]]) -> int:
    """``reward fit-priors [--dataset DIR] [--out DIR] [--preset P] [key=value]``: the priors stage of ``train`` alone
    (:func:`jaxprior.reward.experiment.fit_priors`, with the preset's prior keys); prints the separation."""
    cfg = commands.load_config(args, presets)
    if _help_config(args, presets, cfg):
        return 0
    from jaxprior.reward.dataset import INDEX_FILE, load_dataset
    from jaxprior.reward.experiment import PRIOR_FILES, fit_priors as fit

    data_dir = pathlib.Path(args.dataset)
    if not (data_dir / INDEX_FILE).is_file():
        raise commands.UsageError(f"--dataset {data_dir} holds no {INDEX_FILE}; expected a dataset directory "
                                  f"(write one with: jaxprior reward make-dataset --out {data_dir})")
    out = pathlib.Path(args.out)
    if out.exists() and not out.is_dir():
        raise commands.UsageError(f"--out {out} is a file; expected a directory for the prior files")
    there = [name for name in PRIOR_FILES if (out / name).exists()]
    if there and not args.force:
        raise commands.UsageError(f"--out {out} already holds {', '.join(there)}; pass --force to fit again over "
                                  "them, or choose another --out")
    dataset = load_dataset(data_dir)
    for name in there:  # --force: fit() writes them again (it checks the dataset before writing anything)
        (out / name).unlink()
    _, info = fit(dataset, cfg, out, show_progress=not args.no_progress)
    sep = info["separation"]
    print(f"priors: {out / 'prior.npz'}; held-out {sep['n_expert']} experts / {sep['n_novice']} novices: ROC AUC "
          f"{sep['roc_auc']:.3f} (dynamic {sep['roc_auc_dynamic']:.3f}, safety {sep['roc_auc_safety']:.3f}), "
          f"Spearman {sep['spearman']:.3f}; details in {out / 'separation.json'}")
    if args.json:
        print(json.dumps(info, default=float))
    return 0


def make_dataset(args: argparse.Namespace) -> int:
    """``reward make-dataset --out DIR [--operators 40] [--seed S] [--max-steps 2000]``: prints a one-line summary."""
    from jaxprior.envs.excavator import events
    from jaxprior.reward import dataset as ds
    from jaxprior.reward import operators

    if args.operators < 1:
        raise commands.UsageError(f"--operators must be >= 1, got {args.operators}")
    if not ds.MIN_STEPS <= args.max_steps <= ds.MAX_STEPS:
        raise commands.UsageError(f"--max-steps must be in [{ds.MIN_STEPS}, {ds.MAX_STEPS}], got {args.max_steps}")
    out = pathlib.Path(args.out)
    if out.exists() and not out.is_dir():
        raise commands.UsageError(f"--out {out} is a file; expected a directory for the dataset")
    if out.is_dir() and any(out.iterdir()) and not args.force:
        raise commands.UsageError(f"--out {out} already holds files (an earlier dataset?); choose an empty or new "
                                  "directory, or pass --force to write over it")
    data = operators.make_dataset(args.out, operators=args.operators, seed=args.seed, progress=not args.no_progress,
                                  max_steps=args.max_steps, calibration=args.calibration)
    from jaxprior.reward.figures import write_dataset_figures

    figures = write_dataset_figures(data)
    s = operators.dataset_summary(data)
    print(
        f"{args.out}: {s['sessions']} sessions, {s['experts']} experts (score > {events.EXPERT_THRESHOLD:g}), "
        f"score {s['score_min']:g} .. {s['score_max']:g} (mean {s['score_mean']:.1f}), "
        f"steps {s['min_steps']} .. {s['max_steps']} (mean {s['mean_steps']:.0f}); figures: "
        + ", ".join(p.name for p in figures)
    )
    return 0


def runs_of(saved: Mapping[str, Any]) -> str | None:
    """The verb whose run saved the config dict ``saved`` (``train``: its ``config.json`` or a PPO sub-run's
    checkpoint), or None (:func:`commands.register_runs`)."""
    from jaxprior.reward.experiment import RewardExperimentConfig

    return "train" if set(saved) == {"setting", "ppo"} or commands.fits(RewardExperimentConfig, saved) else None


def _saved(args: argparse.Namespace) -> dict | None:
    """On ``--resume``, the run's ``config.json`` when it reads as a JSON object (:func:`_check_inputs` names what is
    wrong with one that does not)."""
    from jaxprior.reward.experiment import RUN_CONFIG

    if not (commands.resume_of(args)["resume"] and args.run_dir):
        return None
    path = pathlib.Path(args.run_dir) / RUN_CONFIG
    try:
        saved = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return saved if isinstance(saved, dict) else None


def train(args: argparse.Namespace, presets: Mapping[str, Callable[[], Any]]) -> int:
    """``reward train``: the chapter in ``--run-dir``; a started run there continues only with ``--resume``, from
    its saved ``config.json`` with the resume line's overrides on top."""
    cfg = commands.load_config(args, presets, saved=_saved(args))
    if _help_config(args, presets, cfg):
        return 0
    run_dir = commands.require_run_dir(args, reusable=("dataset",))  # a dataset there is the run's input
    _check_inputs(pathlib.Path(run_dir), **commands.resume_of(args))
    from jaxprior.reward.experiment import run

    summary = run(cfg, run_dir, **commands.resume_of(args), show_progress=not args.no_progress)
    print(f"reward prior: report in {pathlib.Path(run_dir) / 'report.md'} ({summary['timings']['total_s']:.0f} s)")
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "config"}, default=float))
    return 0


def _check_inputs(run_dir: pathlib.Path, *, resume: bool, resume_step: int | None) -> None:
    """Refuse, before :func:`jaxprior.reward.experiment.run` writes anything or simulates a dataset, what it would
    refuse only later: an unreadable ``config.json`` of the run to resume, a damaged ``dataset/`` and a
    ``--resume-step`` that no sub-run holds, and a damaged checkpoint of a sub-run (the run directory rules
    themselves are :func:`~jaxprior.reward.experiment.open_experiment`'s)."""
    from jaxprior.core.driver import RunDirError, runs_holding_step, verify_run_checkpoints
    from jaxprior.reward.dataset import INDEX_FILE, load_dataset
    from jaxprior.reward.experiment import RUN_CONFIG, STARTED_MARKS

    if not run_dir.is_dir():
        return
    config = run_dir / RUN_CONFIG
    if resume and config.is_file():
        try:
            json.loads(config.read_text(encoding="utf-8"))
        except UnicodeDecodeError as e:
            raise RunDirError(f"{config}: not UTF-8 text ({e.reason} at byte {e.start}); expected the JSON config "
                              "that `jaxprior reward train` wrote there") from None
        except ValueError as e:
            raise RunDirError(f"{config}: not valid JSON ({e}); expected the JSON config that `jaxprior reward "
                              "train` wrote there") from None
    if (run_dir / "dataset" / INDEX_FILE).exists():
        load_dataset(run_dir / "dataset")  # DatasetError names the file and what is wrong with it
    if resume_step is not None and any((run_dir / m).exists() for m in STARTED_MARKS):
        runs_holding_step(sorted(p for p in (run_dir / "ppo").glob("*/seed*") if p.is_dir()), resume_step)
    if resume:  # a damaged checkpoint is refused before any trainer is built and compiled
        verify_run_checkpoints(run_dir, resume_step=resume_step)


def score(args: argparse.Namespace) -> int:
    """``reward score SESSION [--prior PATH] [--plot PNG] [--json] [--force]``: prints the feedback, writes the plot
    (an existing one only with ``--force``)."""
    from jaxprior.reward.score_tool import feedback, plot_feedback

    for what, path in (("a session CSV file", args.session), ("a prior .npz file", args.prior)):
        if pathlib.Path(path).is_dir():
            raise commands.UsageError(f"{path} is a directory; expected {what}")
    from jaxprior.reward.score_tool import default_plot_path

    # The default plot is the score's own output beside the prior (never among the dataset's sessions), so a rerun
    # replaces it; a plot path the user named is overwritten only with --force.
    png = pathlib.Path(args.plot) if args.plot else default_plot_path(args.session, args.prior)
    if args.plot:
        commands.refuse_overwrite([png], args.force, "--plot")
    else:
        commands.check_out_dir("the feedback directory", png.parent)
    from jaxprior.reward.dataset import load_session

    load_session(args.session)  # a bad session file is named before a missing prior
    prior = pathlib.Path(args.prior)
    if not prior.exists():
        raise commands.UsageError(
            f"--prior {prior}: prior file not found; fit one with `jaxprior reward fit-priors --dataset DIR --out "
            f"{prior.parent}` (it writes {prior.parent / 'prior.npz'}; a dataset comes from `jaxprior reward "
            "make-dataset --out DIR`), or run `make train-reward`")
    try:
        fb = feedback(args.session, args.prior)
    except OSError as e:  # those run_verb does not list (e.g. a device error) are still the input's
        if isinstance(e, commands.INPUT_ERRORS):
            raise
        raise commands.UsageError(str(e)) from None
    png.parent.mkdir(parents=True, exist_ok=True)
    png = plot_feedback(fb, png)
    rate = "" if fb["frames_per_step"] == 1 else f" of {fb['frames_per_step']} frames (the prior's agent rate)"
    print(f"session {fb['session']}: {fb['steps']} steps{rate}, learned score {fb['learned_score']:.1f} "
          f"(total shortfall, 0 = expert-like everywhere; per-step mean R_D {fb['mean_dynamic_reward']:.3f}, R_S {fb['mean_safety_reward']:.3f})"
          + (f", Table 2.2 score {fb['table_2_2_score']:.0f}" if fb["table_2_2_score"] is not None else "")
          + f"; prior fitted on calibration={fb['prior_calibration'] or 'unknown'}")
    for m in fb["mistakes"]:
        what = ", ".join(f"{k} {v}" for k, v in m["infractions"].items()) or "no recorded infraction"
        print(f"  steps {m['start_step']}-{m['end_step']}: {m['term']} reward fell to {m['min_reward']:.2f} ({what})")
    if not fb["mistakes"]:
        print("  no step left the expert range")
    print(f"plot: {png}")
    if args.json:
        print(json.dumps(fb))
    return 0


def sweep(args: argparse.Namespace, presets: Mapping[str, Callable[[], Any]]) -> int:
    """``reward sweep SPEC --run-dir R [--list]``: :mod:`jaxprior.reward.sweep` (``--list`` runs nothing)."""
    from jaxprior.reward import sweep as sw

    try:
        spec = sw.load_spec(args.spec)
        if args.list:
            print(sw.format_plan(sw.plan(sw.merge_recorded(pathlib.Path(args.run_dir), spec), args.run_dir, presets)))
            return 0
        result = sw.run_sweep(spec, args.run_dir, presets, show_progress=not args.no_progress)
    except sw.SweepError as e:
        raise commands.UsageError(str(e)) from None
    print(f"sweep {args.run_dir}: {sum(c['state'] == 'done' for c in result['cells'])}/{len(result['cells'])} cells "
          f"done; frontier: {result['frontier']}.md")
    return 0


def _sweep_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help='JSON spec: {"preset": P, "common": ["key=value", ...], "cells": {NAME: [...]}}')
    p.add_argument("--run-dir", required=True, help="sweep directory: one sub-directory per cell, sweep.json")
    p.add_argument("--list", action="store_true", help="print every cell with its state and run nothing")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")


def build_parser(presets: Mapping[str, Callable[[], Any]]) -> argparse.ArgumentParser:
    """The parser of every ``jaxprior reward`` verb."""
    parser, sub = commands.verb_parser(PROG, "Thesis chapter 2: reward prior from expert demonstrations.", VERBS)
    _make_dataset_args(sub.add_parser("make-dataset", help=VERBS["make-dataset"], description=VERBS["make-dataset"]))
    commands.add_run_args(sub.add_parser("train", help=VERBS["train"], description=VERBS["train"]), presets,
                          default_preset="cpu", default_run_dir="runs/reward")
    _fit_priors_args(sub.add_parser("fit-priors", help=VERBS["fit-priors"], description=VERBS["fit-priors"]), presets)
    _score_args(sub.add_parser("score", help=VERBS["score"], description=VERBS["score"]))
    _sweep_args(sub.add_parser("sweep", help=VERBS["sweep"], description=VERBS["sweep"]))
    sub.add_parser("presets", help=VERBS["presets"], description=VERBS["presets"])
    return parser


def main(argv: Sequence[str], presets: Mapping[str, Callable[[], Any]]) -> int:
    """Run one ``jaxprior reward`` verb; returns the exit status (2 for bad input, with one line on stderr)."""
    try:
        args = build_parser(presets).parse_args(list(argv))
    except SystemExit as e:  # argparse: --help (0) or a malformed command line (2, usage on stderr)
        return e.code if isinstance(e.code, int) else 2
    prog = f"{PROG} {args.verb}"
    if args.verb == "make-dataset":
        return commands.run_verb(prog, lambda: make_dataset(args))
    if args.verb == "train":
        return commands.run_verb(prog, lambda: train(args, presets))
    if args.verb == "fit-priors":
        return commands.run_verb(prog, lambda: fit_priors(args, presets))
    if args.verb == "sweep":
        return commands.run_verb(prog, lambda: sweep(args, presets))
    if args.verb == "score":
        return commands.run_verb(prog, lambda: score(args))
    return commands.run_verb(prog, lambda: commands.list_presets(presets))
