"""``jaxprior <prior> <verb>``: the command line the Makefile and users call.

Implemented now: ``ppo train`` (the core PPO on a Brax env, with presets, ``key=value`` overrides,
``--resume``), ``ppo presets``, ``demo``, ``metrics atari`` (Atari 100k human-normalised metrics),
``reward ...`` (chapter 2), ``dart ...`` (chapter 3) and ``stride ...`` (chapter 4). ``PENDING`` lists
chapters whose commands only print the issue that tracks them (none at the moment).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

#: Chapters that are not built yet: command -> (what, issue).
PENDING: dict = {}


def pending(command: str) -> int:
    what, issue = PENDING[command]
    print(f"jaxprior {command}: not implemented yet — {what} is tracked in issue #{issue}.", file=sys.stderr)
    return 1


def _add_run_args(p: argparse.ArgumentParser, chapter: str, default_dir: str) -> None:
    p.add_argument("--preset", default="cpu", help="named preset from experiments/ (see `jaxprior %s presets`)" % chapter)
    p.add_argument("--run-dir", default=default_dir, help="output directory (metrics, TensorBoard, checkpoints)")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --run-dir")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--help-config", action="store_true", help="print every config key with its doc and exit")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line at the end")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. ppo.num_envs=128")


def _load_config(chapter: str, args):
    import experiments
    from jaxprior.core.config import describe, override

    cfg = experiments.get(chapter, args.preset)
    if args.help_config:
        print(describe(cfg))
        raise SystemExit(0)
    return override(cfg, args.overrides)


def cmd_ppo_train(args) -> int:
    from jaxprior.core.config import to_dict
    from jaxprior.core.reporting import plot_metrics
    from jaxprior.brax_ppo.experiment import build_ppo
    from jaxprior.core.driver import run_ppo

    cfg = _load_config("ppo", args)
    ppo = build_ppo(cfg)
    summary = run_ppo(
        ppo,
        run_dir=args.run_dir,
        seed=cfg.seed,
        config_dict=to_dict(cfg),
        resume=args.resume,
        checkpoint_every=cfg.checkpoint_every,
        keep_checkpoints=cfg.keep_checkpoints,
        show_progress=not args.no_progress,
    )
    summary.pop("state")
    run_dir = pathlib.Path(args.run_dir)
    plot_metrics(run_dir / "metrics.jsonl", ["episode_return", "value_loss", "entropy"], run_dir / "learning_curve.png",
                 title=f"PPO on {cfg.env}")
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    ev = summary.get("eval", {})
    print(
        f"ppo {cfg.env}: {summary['updates']} updates, {summary['env_steps']} env steps in {summary['wall_s']:.1f}s "
        f"({summary['env_steps_per_s']:.0f} steps/s); eval return {ev.get('eval_return', float('nan')):.1f}; "
        f"outputs in {run_dir}"
    )
    if args.json:
        print(json.dumps(summary))
    return 0


#: `jaxprior reward VERB`: verb -> (module, function) taking the remaining argv.
REWARD_VERBS = {
    "score": ("jaxprior.reward.score_tool", "main"),
    "make-dataset": ("jaxprior.reward.operators", "main"),
    "train": ("jaxprior.cli", "cmd_reward_train"),
}


def cmd_reward_train(argv: list[str]) -> int:
    """`jaxprior reward train`: dataset → priors → 4 reward settings → Table 2.6, Fig. 2.12, report.

    Re-running with the same --run-dir continues where it stopped: an existing dataset and prior are
    reused and every PPO run resumes from its newest checkpoint.
    """
    from jaxprior.reward.experiment import run

    p = argparse.ArgumentParser(prog="jaxprior reward train", description=cmd_reward_train.__doc__.split("\n")[0])
    _add_run_args(p, "reward", "runs/reward")
    args = p.parse_args(argv)
    cfg = _load_config("reward", args)
    summary = run(cfg, args.run_dir, show_progress=not args.no_progress)
    print(f"reward prior: report in {pathlib.Path(args.run_dir) / 'report.md'} ({summary['timings']['total_s']:.0f} s)")
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "config"}, default=float))
    return 0


def cmd_reward(rest: list[str]) -> int:
    import importlib

    if not rest or rest[0] not in REWARD_VERBS:
        got = rest[0] if rest else "nothing"
        print(f"jaxprior reward: expected a verb from {sorted(REWARD_VERBS)}, got {got}", file=sys.stderr)
        return 2
    module, fn = REWARD_VERBS[rest[0]]
    return getattr(importlib.import_module(module), fn)(rest[1:])


def cmd_presets(chapter: str) -> int:
    import experiments

    for name, factory in sorted(experiments.presets(chapter).items()):
        doc = (factory.__doc__ or "").strip().split("\n")[0]
        print(f"{name:10s} {doc}")
    return 0


def cmd_demo(args) -> int:
    from jaxprior.demo import run_demo

    return run_demo(pathlib.Path(args.out), show_progress=not args.no_progress)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxprior", description="Learnable, discrete, adaptive priors for RL in JAX.")
    sub = parser.add_subparsers(dest="command", required=True)

    ppo = sub.add_parser("ppo", help="the core compiled PPO on Brax environments")
    ppo_sub = ppo.add_subparsers(dest="verb", required=True)
    train = ppo_sub.add_parser("train", help="train PPO (preset + overrides)")
    _add_run_args(train, "ppo", "runs/ppo")
    ppo_sub.add_parser("presets", help="list the PPO presets")

    demo = sub.add_parser("demo", help="run everything that exists end to end at CPU size; report in --out")
    demo.add_argument("--out", default="runs/demo")
    demo.add_argument("--no-progress", action="store_true")

    reward = sub.add_parser("reward", help="thesis ch. 2 reward prior: `reward score SESSION.csv`, `reward make-dataset`, `reward train`")
    reward.add_argument("rest", nargs=argparse.REMAINDER)

    metrics = sub.add_parser("metrics", help="benchmark metrics: `jaxprior metrics atari SCORES.csv [--json] [--compare]`")
    metrics.add_argument("rest", nargs=argparse.REMAINDER)

    dart = sub.add_parser("dart", help="thesis ch. 3 DART: `dart train --game G`, `dart attention CKPT --out PNG`, `dart random-baseline --game G`")
    dart.add_argument("rest", nargs=argparse.REMAINDER)

    stride = sub.add_parser("stride", help="thesis ch. 4 STRIDE: `stride train`, `stride surgery CKPT --out NEW`, `stride trace CKPT`")
    stride.add_argument("rest", nargs=argparse.REMAINDER)

    for name, (what, issue) in PENDING.items():
        p = sub.add_parser(name, help=f"{what} (not implemented yet, issue #{issue})")
        p.add_argument("rest", nargs=argparse.REMAINDER)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "reward":
        return cmd_reward(args.rest)
    if args.command == "dart" and args.rest[:1] == ["random-baseline"]:
        from jaxprior.dart.random_baseline import main as random_baseline_main

        return random_baseline_main(args.rest[1:])
    if args.command == "dart":
        from jaxprior.dart.experiment import main as dart_main

        return dart_main(args.rest)
    if args.command == "stride":
        from jaxprior.stride.experiment import main as stride_main

        return stride_main(args.rest)
    if args.command in PENDING:
        return pending(args.command)
    from jaxprior.core.config import ConfigError
    from jaxprior.core.checkpoint import CheckpointError

    try:
        if args.command == "ppo":
            return cmd_ppo_train(args) if args.verb == "train" else cmd_presets("ppo")
        if args.command == "demo":
            return cmd_demo(args)
        if args.command == "metrics":
            from jaxprior.eval.metrics import main as metrics_main

            return metrics_main(args.rest)
    except (ConfigError, CheckpointError, ValueError, FileExistsError, FileNotFoundError) as e:
        print(f"jaxprior: error: {e}", file=sys.stderr)
        return 2
    except FloatingPointError as e:  # trainer.NonFiniteError: the last good checkpoint is kept
        print(f"jaxprior: training diverged: {e}", file=sys.stderr)
        return 3
    raise AssertionError(args.command)


if __name__ == "__main__":
    sys.exit(main())
