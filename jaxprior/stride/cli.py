"""``jaxprior stride VERB`` (thesis ch. 4); :func:`main` takes the argv after ``stride`` and the chapter's presets
(``experiments/stride.py``) and returns an exit status. The grammar is :mod:`jaxprior.core.commands`'.

* ``train [--preset cpu|paper] [--run-dir DIR] [--order 1|2] [--resume] [key=value ...]``: the curriculum of
  every method of the preset, then Fig. 4.5 speed-up, forgetting table, Fig. 4.6 reuse matrix, skill trace and
  codeword usage, into DIR (default ``runs/stride``; :func:`jaxprior.stride.experiment.train`).
* ``adapt [--preset ...] [--run-dir DIR] [--base B] [--targets T ...] [--resume] [key=value ...]``: the
  base-policy adaptation of Table 4.2 / Fig. 4.4: Aim + Run, then Aim + Crouch and Aim + Walk from it, for
  every method of the preset; ``table42.csv`` and curves in DIR (default ``runs/stride_adapt``).
* ``surgery CHECKPOINT --out NEW [--disable CODE]... [--rename CODE NAME]... [--swap A B]...``: codeword
  surgery on a ``policy/`` checkpoint, written to NEW.
* ``trace CHECKPOINT --behaviour B [--out FILE.csv|FILE.png] [--steps T] [--force]``: the skill trace of the
  checkpoint's policy for behaviour B, CSV and PNG next to each other (default: ``skill_trace_b<B>.csv/png`` in
  the checkpoint's behaviour directory); an existing CSV or PNG is overwritten only with ``--force``.
* ``presets``: the named presets, one line each.
"""

from __future__ import annotations

import json
import pathlib
import sys
import time
from typing import Any, Callable, Mapping, Sequence

from jaxprior.core import commands

PROG = "jaxprior stride"

VERBS: dict[str, str] = {
    "train": "continual curriculum of STRIDE and its baselines (Fig. 4.5, 4.6, forgetting table)",
    "adapt": "adapt an Aim + Run base policy to Aim + Crouch and Aim + Walk (Table 4.2, Fig. 4.4)",
    "surgery": "codeword surgery (disable, rename, swap) on a STRIDE policy checkpoint",
    "trace": "skill trace (CSV + PNG) of a STRIDE policy checkpoint for one behaviour",
    "presets": "list the named presets",
}


def _parser(presets: Mapping[str, Callable[[], Any]]):
    from jaxprior.stride import adaptation

    parser, sub = commands.verb_parser(PROG, "STRIDE (thesis ch. 4): growing skill codebook, curriculum, surgery", VERBS)
    p = sub.add_parser("train", help=VERBS["train"], description=VERBS["train"])
    commands.add_run_args(p, presets, default_run_dir="runs/stride")
    p.add_argument("--order", type=int, choices=(1, 2), default=None, help="curriculum order (1: root Run, 2: root Walk)")
    p = sub.add_parser("adapt", help=VERBS["adapt"], description=VERBS["adapt"])
    commands.add_run_args(p, presets, default_run_dir="runs/stride_adapt")
    p.add_argument("--base", default=adaptation.BASE, help=f"base behaviour (default {adaptation.BASE})")
    p.add_argument("--targets", nargs="+", default=list(adaptation.TARGETS), help=f"target behaviours (default {' '.join(adaptation.TARGETS)})")
    p = sub.add_parser("surgery", help=VERBS["surgery"], description=VERBS["surgery"])
    p.add_argument("checkpoint", help="a policy/ checkpoint directory")
    p.add_argument("--out", required=True, help="the new checkpoint directory (must not exist or be empty)")
    p.add_argument("--disable", action="append", default=[], type=int, metavar="CODE")
    p.add_argument("--rename", action="append", default=[], nargs=2, metavar=("CODE", "NAME"))
    p.add_argument("--swap", action="append", default=[], nargs=2, type=int, metavar=("A", "B"))
    p = sub.add_parser("trace", help=VERBS["trace"], description=VERBS["trace"])
    p.add_argument("checkpoint", help="a policy/ checkpoint directory")
    p.add_argument("--behaviour", type=int, required=True, help="1-based behaviour (slot) to run")
    p.add_argument("--out", default=None, help="FILE.csv or FILE.png (both are written; default: "
                   "skill_trace_b<B>.csv/png next to the checkpoint, in its behaviour's run directory)")
    p.add_argument("--steps", type=int, default=None, help="steps to roll out (default: the run's trace_steps)")
    p.add_argument("--force", action="store_true", help="overwrite the CSV and PNG if they already exist")
    sub.add_parser("presets", help=VERBS["presets"], description=VERBS["presets"])
    return parser


def _json(summary: dict) -> None:
    from jaxprior.stride.curriculum import json_default

    print(json.dumps(summary, default=json_default))


def _require_started(run_dir: pathlib.Path, a, started: bool) -> None:
    """``--resume`` / ``--resume-step`` need a started run in ``run_dir`` (the curriculum itself would start one),
    whose checkpoints are readable (:func:`~jaxprior.core.driver.verify_run_checkpoints`)."""
    from jaxprior.core.driver import RunDirError, verify_run_checkpoints

    resume = commands.resume_of(a)
    if resume["resume"] and not started:
        raise RunDirError(f"nothing to resume: {run_dir} holds no started run; start the run without --resume")
    if resume["resume"]:  # a damaged checkpoint is refused before any behaviour's trainer is built and compiled
        verify_run_checkpoints(run_dir, resume_step=resume["resume_step"])


def runs_of(saved: Mapping[str, Any]) -> str | None:
    """The verb whose run saved the config dict ``saved`` (a behaviour's training checkpoint of ``train`` or
    ``adapt``: ``{"curriculum", "method", ...}``), or None (:func:`commands.register_runs`)."""
    return "train (or adapt)" if {"curriculum", "method"} <= set(saved) else None


def _saved_curriculum(a) -> dict | None:
    """On ``--resume``, the curriculum config the run saved: ``adaptation_config.json``'s for ``adapt``, else the one
    in its first behaviour's training checkpoint (``None`` where there is none to read)."""
    from jaxprior.core.checkpoint import CheckpointError, Checkpointer
    from jaxprior.core.driver import checkpoint_roots

    if not (commands.resume_of(a)["resume"] and a.run_dir):
        return None
    root = pathlib.Path(a.run_dir)
    if a.verb == "adapt":
        try:
            saved = json.loads((root / "adaptation_config.json").read_text(encoding="utf-8")).get("curriculum")
        except (OSError, ValueError, AttributeError):
            return None
        return saved if isinstance(saved, dict) else None
    for directory in checkpoint_roots(root):
        try:
            with Checkpointer(directory, create=False) as ckpt:
                config = ckpt.restore_metadata().get("config")
        except CheckpointError:
            continue  # a damaged one is named by verify_run_checkpoints
        if isinstance(config, dict) and isinstance(config.get("curriculum"), dict):
            return config["curriculum"]
    return None


def _train(a, presets) -> int:
    from jaxprior.stride import experiment

    extra = []
    if a.order is not None and a.preset in presets:
        # As many behaviours of that order as the preset has; key=value overrides still apply on top.
        extra = [f"behaviours={','.join(experiment.ordered(presets[a.preset](), a.order).behaviours)}"]
    cfg = commands.load_config(a, presets, extra, saved=_saved_curriculum(a))  # a resume: the saved config
    if commands.help_config(a, cfg):
        return 0
    run_dir = commands.require_run_dir(a)
    root = pathlib.Path(run_dir)
    _require_started(root, a, any((root / m).is_dir() and any((root / m).iterdir()) for m in cfg.methods))
    t0 = time.perf_counter()
    s = experiment.train(cfg, run_dir, **commands.resume_of(a), show_progress=not a.no_progress, preset=a.preset)
    wall = time.perf_counter() - t0
    print(f"stride: {len(s['behaviours'])} behaviours × {len(s['methods'])} methods in {wall:.0f} s; outputs in {run_dir}")
    bad = experiment.frozen_failures(s)
    if "active_slices" in s:
        print(f"  active codebook slices per behaviour: {s['active_slices']}; earlier slices frozen: {not bad}")
    for r in s["speedup"]:
        print("  " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()))
    if a.json:
        _json(s)
    if bad:
        print(f"{PROG} train: FROZEN CHECK FAILED: {bad}", file=sys.stderr)
        return 2
    return 0


def _adapt(a, presets) -> int:
    from jaxprior.stride import adaptation
    from jaxprior.stride import experiment

    cfg = adaptation.adaptation_config(commands.load_config(a, presets, saved=_saved_curriculum(a)), a.base, a.targets)
    if commands.help_config(a, cfg):
        return 0
    run_dir = commands.require_run_dir(a)
    root = pathlib.Path(run_dir)
    _require_started(root, a, (root / "adaptation_config.json").exists() or (root / "base").exists())
    s = experiment.adapt(cfg, run_dir, base=a.base, targets=a.targets, **commands.resume_of(a), show_progress=not a.no_progress,
                preset=a.preset)
    print(f"stride adapt: task {s['task']}, {len(s['methods'])} methods in {s['wall_s']:.0f} s; outputs in {run_dir}")
    print(adaptation.format_table(s["rows"]))
    if a.json:
        _json(s)
    bad = [t for t, f in s["frozen_check"].items() if not (f and f["ok"])]
    if bad:
        print(f"{PROG} adapt: FROZEN CHECK FAILED for {bad}", file=sys.stderr)
        return 2
    return 0


def _surgery(a) -> int:
    from jaxprior.stride import experiment

    try:
        renames = [(int(c), n) for c, n in a.rename]
    except ValueError:
        raise commands.UsageError(f"--rename expects CODE NAME with an integer CODE, got {a.rename}") from None
    commands.check_out_dir("--out", a.out)
    out = experiment.surgery(a.checkpoint, a.out, disable=a.disable, rename=renames, swap=a.swap)
    print(f"surgery: wrote {out}")
    return 0


def _trace(a) -> int:
    from jaxprior.stride import experiment

    out = pathlib.Path(a.out) if a.out is not None else experiment.default_trace_path(a.checkpoint, a.behaviour)
    commands.refuse_overwrite([out.with_suffix(".csv"), out.with_suffix(".png")], a.force)
    t = experiment.trace(a.checkpoint, a.behaviour, a.out, a.steps)
    segs = t["segments"]
    print(f"trace: {len(t['records'])} steps, {len(segs)} segments: " + " → ".join(s["code_name"] for s in segs[:12]))
    print(f"trace: wrote {t['csv']} and {t['png']}")
    return 0


def main(argv: Sequence[str], presets: Mapping[str, Callable[[], Any]]) -> int:
    """Run one ``jaxprior stride`` verb; ``presets`` is the chapter's table (``experiments.presets("stride")``)."""
    a = _parser(presets).parse_args(list(argv))
    verbs = {
        "train": lambda: _train(a, presets),
        "adapt": lambda: _adapt(a, presets),
        "surgery": lambda: _surgery(a),
        "trace": lambda: _trace(a),
        "presets": lambda: commands.list_presets(presets),
    }
    return commands.run_verb(f"{PROG} {a.verb}", verbs[a.verb])
