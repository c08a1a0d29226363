"""``jaxprior dart VERB ...``: the command line of thesis chapter 3 (DART on Atari 100k and Crafter).

Verbs (:data:`VERBS`), each with the grammar of :mod:`jaxprior.core.commands`:

* ``train --game G [--preset cpu|paper] --run-dir DIR [--resume] [key=value ...] [--set key=value ...]``:
  :func:`jaxprior.dart.experiment.train`; ``--help-config`` lists every key of the (overridden) preset;
* ``attention RUN_OR_CHECKPOINT_DIR [--out PNG] [--states N] [--json] [--force]``: the Fig. 3.3 heat map
  (:func:`jaxprior.dart.experiment.attention`; default PNG: ``attention.png`` in the run directory, overwritten
  only with ``--force``);
* ``random-baseline ...``: the uniform-random policy's test-mode returns (:mod:`jaxprior.dart.random_baseline`,
  which parses its own arguments);
* ``presets``: the named presets, one line each.
"""

from __future__ import annotations

import json
import pathlib
from typing import Any, Callable, Mapping, Sequence

from jaxprior.core import commands

PROG = "jaxprior dart"

#: verb -> one-line help.
VERBS: dict[str, str] = {
    "train": "train DART on one game (collect, tokenizer, world model, actor-critic), then evaluate and report",
    "attention": "Fig. 3.3 attention heat map of a checkpoint's policy",
    "random-baseline": "test-mode returns of the uniform-random policy on one game",
    "presets": "list the DART presets",
}


def _parser(presets: commands.Presets):
    parser, sub = commands.verb_parser(PROG, "DART (thesis ch. 3) on Atari 100k and Crafter.", VERBS)
    t = sub.add_parser("train", help=VERBS["train"], description=VERBS["train"])
    t.add_argument("--game", default=None, help="Atari 100k game (ALE name), Crafter, or a JAX-native game "
                   "(MinAtar-Breakout|-Asterix|-Freeway|-SpaceInvaders, PixelCatch: --preset minatar); "
                   "default: the preset's")
    commands.add_run_args(t, presets)
    a = sub.add_parser("attention", help=VERBS["attention"], description=VERBS["attention"])
    a.add_argument("checkpoint_dir", help="run directory or its checkpoints/ directory")
    a.add_argument("--out", default=None, help="PNG path of the heat map (default: attention.png in the run directory)")
    a.add_argument("--states", type=int, default=20, help="replayed states to average over")
    a.add_argument("--json", action="store_true", help="print the map as JSON (mem_share last)")
    a.add_argument("--force", action="store_true", help="overwrite the PNG if it already exists")
    sub.add_parser("random-baseline", help=VERBS["random-baseline"], add_help=False)
    sub.add_parser("presets", help=VERBS["presets"], description=VERBS["presets"])
    return parser


def runs_of(saved: Mapping[str, Any]) -> str | None:
    """The verb whose run saved the config dict ``saved`` (``train``), or None (:func:`commands.register_runs`)."""
    from jaxprior.dart.agent import DartConfig

    return "train" if commands.fits(DartConfig, saved) else None


def _train(args, presets: commands.Presets) -> int:
    from jaxprior.core.driver import saved_config, verify_run_checkpoints
    from jaxprior.dart import experiment

    resume = commands.resume_of(args)
    saved = saved_config(args.run_dir, resume_step=resume["resume_step"]) if resume["resume"] and args.run_dir else None
    # a resume: the run's saved config with the overrides on top
    cfg = commands.load_config(args, presets, extra=[f"game={args.game}"] if args.game else [], saved=saved)
    if commands.help_config(args, cfg):
        return 0
    run_dir = commands.require_run_dir(args)
    if resume["resume"]:  # a damaged checkpoint is refused before the agent is built and compiled
        verify_run_checkpoints(run_dir, resume_step=resume["resume_step"])
    summary = experiment.train(cfg, run_dir, **commands.resume_of(args), show_progress=not args.no_progress)
    summary.pop("state")
    print(f"DART {cfg.game}: eval mean return {summary['eval_mean']:.2f} after {summary['env_steps']} env steps "
          f"({summary['timings']['total_s']:.0f} s); report in {pathlib.Path(run_dir) / 'report.md'}")
    if args.json:
        print(json.dumps(summary))
    return 0


def _check_dart_checkpoint(path: str) -> None:
    """Refuse (:class:`~jaxprior.core.commands.UsageError`) a checkpoint whose metadata holds no DART config (a PPO
    run, a STRIDE policy) before a DART agent is built from it; missing and damaged checkpoints raise the
    :class:`~jaxprior.core.checkpoint.CheckpointError` of :class:`~jaxprior.core.checkpoint.Checkpointer`."""
    from jaxprior.core import config as cfglib
    from jaxprior.core.checkpoint import Checkpointer
    from jaxprior.dart import experiment
    from jaxprior.dart.agent import DartConfig

    with Checkpointer(experiment.checkpoints_of(path), create=False) as ckpt:
        meta = ckpt.restore_metadata()
    try:
        cfglib.from_dict(DartConfig, meta.get("config"))
    except (cfglib.ConfigError, TypeError, AttributeError) as e:
        reason = str(e).split(";")[0]
        raise commands.UsageError(f"{path}: not a DART checkpoint (the config of {meta['checkpoint_path']} is not "
                                  f"a DART config: {reason}); expected the run directory of `jaxprior dart train` "
                                  "or its checkpoints/") from None


def _attention(args) -> int:
    from jaxprior.dart import experiment

    commands.refuse_overwrite([args.out or experiment.default_attention_png(args.checkpoint_dir)], args.force)
    _check_dart_checkpoint(args.checkpoint_dir)
    out = experiment.attention(args.checkpoint_dir, args.out, states=args.states)
    print(f"attention map of {out['states']} states written to {out['png']}; MEM share {out['mem_share']:.4f}")
    if args.json:
        print(json.dumps(out))
    return 0


def main(argv: Sequence[str], presets: Mapping[str, Callable[[], Any]]) -> int:
    """Run one ``jaxprior dart`` verb; returns the exit status (2 for bad input, 3 diverged, 130 Ctrl-C)."""
    argv = list(argv)
    if argv[:1] == ["random-baseline"]:  # its own parser and error lines
        from jaxprior.dart import random_baseline

        return random_baseline.main(argv[1:])
    args = _parser(presets).parse_args(argv)
    if args.verb == "presets":
        return commands.list_presets(presets)
    if args.verb == "train":
        return commands.run_verb(f"{PROG} train", lambda: _train(args, presets))
    return commands.run_verb(f"{PROG} attention", lambda: _attention(args))
