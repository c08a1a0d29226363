"""``jaxprior ppo VERB``: the core PPO on a Brax environment (``train``, ``presets``)."""

from __future__ import annotations

import json
import pathlib
from typing import Any, Callable, Mapping, Sequence

from jaxprior.core import commands

VERBS = {
    "train": "train PPO on a Brax env (preset + key=value overrides); metrics, checkpoints, learning curve",
    "presets": "list the PPO presets",
}


def runs_of(saved: Mapping[str, Any]) -> str | None:
    """The verb whose run saved the config dict ``saved`` (``train``), or None (:func:`commands.register_runs`)."""
    from jaxprior.brax_ppo.experiment import PPORunConfig

    return "train" if commands.fits(PPORunConfig, saved) else None


def train(args, presets: Mapping[str, Callable[[], Any]]) -> int:
    from jaxprior.brax_ppo.experiment import build_ppo
    from jaxprior.core.driver import check_run, run_ppo, saved_config
    from jaxprior.core.reporting import plot_metrics

    resume = commands.resume_of(args)
    saved = saved_config(args.run_dir, resume_step=resume["resume_step"]) if resume["resume"] and args.run_dir else None
    cfg = commands.load_config(args, presets, saved=saved)  # a resume: the run's saved config, overrides on top
    if commands.help_config(args, cfg):
        return 0
    run_dir = pathlib.Path(commands.require_run_dir(args))
    # The run directory (and a damaged checkpoint to resume) is refused before the env and PPO are built and compiled.
    check_run(run_dir, config_dict=cfg, **commands.resume_of(args), verify=True)
    summary = run_ppo(build_ppo(cfg), run_dir=run_dir, seed=cfg.seed, config_dict=cfg, **commands.resume_of(args),
                      checkpoint_every=cfg.checkpoint_every, keep_checkpoints=cfg.keep_checkpoints,
                      show_progress=not args.no_progress, desc=f"ppo {cfg.env}")
    summary.pop("state")
    plot_metrics(run_dir / "metrics.jsonl", ["episode_return", "value_loss", "entropy"], run_dir / "learning_curve.png",
                 title=f"PPO on {cfg.env}")
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    ev = summary.get("eval", {})
    ret = ev.get("eval_return", float("nan"))
    if summary["updates_this_call"] == 0:
        print(f"ppo {cfg.env}: the run in {run_dir} had finished ({summary['updates']} updates, "
              f"{summary['env_steps']} env steps); evaluated again: return {ret:.1f}")
    else:
        print(f"ppo {cfg.env}: {summary['updates']} updates, {summary['env_steps']} env steps; this call "
              f"{summary['updates_this_call']} updates in {summary['wall_s']:.1f}s ({summary['env_steps_per_s']:.0f} "
              f"steps/s); eval return {ret:.1f}; outputs in {run_dir}")
    if args.json:
        print(json.dumps(summary))
    return 0


def main(argv: Sequence[str], presets: Mapping[str, Callable[[], Any]]) -> int:
    """``jaxprior ppo train|presets ...``; returns the exit status."""
    parser, sub = commands.verb_parser("jaxprior ppo", "The core compiled PPO on Brax environments.", VERBS)
    t = sub.add_parser("train", help=VERBS["train"], description=VERBS["train"])
    commands.add_run_args(t, presets, default_run_dir="runs/ppo")
    sub.add_parser("presets", help=VERBS["presets"])
    args = parser.parse_args(list(argv))
    if args.verb == "presets":
        return commands.list_presets(presets)
    return commands.run_verb("jaxprior ppo train", lambda: train(args, presets))
