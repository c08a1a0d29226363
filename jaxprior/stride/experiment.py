"""``jaxprior stride VERB`` (thesis ch. 4): ``train``, ``surgery`` and ``trace``; :func:`main` takes the argv
after ``stride`` and returns an exit status.

* ``train --preset cpu|paper --run-dir DIR [--order 1|2] [--resume] [--set key=value ...]``: the curriculum of
  :func:`jaxprior.stride.curriculum.run_experiment` (every method of the preset, then Fig. 4.5 speed-up,
  forgetting table, Fig. 4.6 reuse matrix, skill trace, codeword usage) into DIR.
* ``adapt --preset cpu|paper --run-dir DIR [--base B] [--targets T ...] [--resume] [--set key=value ...]``: the
  base-policy adaptation of Table 4.2 / Fig. 4.4 (:mod:`jaxprior.stride.adaptation`): Aim + Run, then
  Aim + Crouch and Aim + Walk from it, for every method of the preset; ``table42.csv`` and curves in DIR.
* ``surgery CHECKPOINT --out NEW [--disable CODE]... [--rename CODE NAME]... [--swap A B]...``: codeword
  surgery (:mod:`jaxprior.stride.surgery`) on a ``policy/`` checkpoint, written to NEW.
* ``trace CHECKPOINT --behaviour B --out FILE.csv|FILE.png``: roll the checkpoint's policy for behaviour B
  out in its env (deterministic, ``trace_steps`` steps, world 0) and write the skill trace as CSV and PNG
  (both, next to each other), with the names of the checkpoint's ``code_names.json``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time


def _train(argv) -> int:
    import experiments.stride as presets
    from jaxprior.core import config as cfglib
    from jaxprior.stride import curriculum as C

    p = argparse.ArgumentParser(prog="jaxprior stride train", description="STRIDE continual curriculum and baselines")
    p.add_argument("--preset", default="cpu", choices=sorted(presets.PRESETS))
    p.add_argument("--run-dir", default="runs/stride")
    p.add_argument("--order", type=int, choices=(1, 2), default=None, help="curriculum order (1: root Run, 2: root Walk)")
    p.add_argument("--resume", action="store_true", help="continue a run in --run-dir")
    p.add_argument("--set", action="append", default=[], metavar="key=value", help="config override (repeatable)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--help-config", action="store_true", help="print every config key and exit")
    a = p.parse_args(argv)
    cfg = presets.PRESETS[a.preset]()
    if a.help_config:
        print(cfglib.describe(cfg))
        return 0
    if a.order is not None:
        order = C.ORDER_1 if a.order == 1 else C.ORDER_2
        n = len(cfg.behaviours)
        cfg = cfglib.override(cfg, [f"behaviours={','.join(order[:n])}"])
    cfg = cfglib.override(cfg, a.set)
    t0 = time.perf_counter()
    try:
        s = C.run_experiment(cfg, a.run_dir, resume=a.resume, show_progress=not a.no_progress)
    except FileExistsError as err:
        print(f"jaxprior stride train: {err}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    fc = s.get("frozen_check") or []
    print(f"stride: {len(s['behaviours'])} behaviours × {len(s['methods'])} methods in {wall:.0f} s; outputs in {a.run_dir}")
    if "active_slices" in s:
        print(f"  active codebook slices per behaviour: {s['active_slices']}; earlier slices frozen: "
              f"{all(f and f['ok'] for f in fc)}")
        if not all(f and f["ok"] for f in fc):
            print("  FROZEN CHECK FAILED:", [f["mismatches"] for f in fc if f and not f["ok"]], file=sys.stderr)
            return 2
    for r in s["speedup"]:
        print("  " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()))
    return 0


def _adapt(argv) -> int:
    import experiments.stride as presets
    from jaxprior.core import config as cfglib
    from jaxprior.stride import adaptation as A

    p = argparse.ArgumentParser(prog="jaxprior stride adapt", description="Table 4.2: adapt an Aim + Run base policy")
    p.add_argument("--preset", default="cpu", choices=sorted(presets.PRESETS))
    p.add_argument("--run-dir", default="runs/stride_adapt")
    p.add_argument("--base", default=A.BASE)
    p.add_argument("--targets", nargs="+", default=list(A.TARGETS))
    p.add_argument("--resume", action="store_true", help="continue a run in --run-dir")
    p.add_argument("--set", action="append", default=[], metavar="key=value", help="config override (repeatable)")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    try:
        cfg = cfglib.override(presets.PRESETS[a.preset](), a.set)
        cfg = A.adaptation_config(cfg, a.base, a.targets)
    except (cfglib.ConfigError, ValueError) as err:
        print(f"jaxprior stride adapt: {err}", file=sys.stderr)
        return 2
    try:
        s = A.run_adaptation(cfg, a.run_dir, base=a.base, targets=a.targets, resume=a.resume, show_progress=not a.no_progress)
    except (FileExistsError, ValueError) as err:
        print(f"jaxprior stride adapt: {err}", file=sys.stderr)
        return 2
    print(f"stride adapt: task {s['task']}, {len(s['methods'])} methods in {s['wall_s']:.0f} s; outputs in {a.run_dir}")
    print(A.format_table(s["rows"]))
    bad = [t for t, f in s["frozen_check"].items() if not (f and f["ok"])]
    if bad:
        print(f"  FROZEN CHECK FAILED for {bad}", file=sys.stderr)
        return 2
    return 0


def _surgery(argv) -> int:
    from jaxprior.stride import surgery

    p = argparse.ArgumentParser(prog="jaxprior stride surgery", description="codeword surgery on a STRIDE policy checkpoint")
    p.add_argument("checkpoint")
    p.add_argument("--out", required=True)
    p.add_argument("--disable", action="append", default=[], type=int, metavar="CODE")
    p.add_argument("--rename", action="append", default=[], nargs=2, metavar=("CODE", "NAME"))
    p.add_argument("--swap", action="append", default=[], nargs=2, type=int, metavar=("A", "B"))
    a = p.parse_args(argv)
    try:
        renames = [(int(c), n) for c, n in a.rename]
    except ValueError:
        print(f"jaxprior stride surgery: --rename expects CODE NAME with an integer CODE, got {a.rename}", file=sys.stderr)
        return 2
    try:
        out = surgery.apply_surgery(a.checkpoint, a.out, disable=a.disable, rename=renames, swap=[tuple(s) for s in a.swap])
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        print(f"jaxprior stride surgery: {err}", file=sys.stderr)
        return 2
    print(f"surgery: wrote {out}")
    return 0


def rollout_obs(ckpt, behaviour: int, steps: int | None = None, seed: int = 0):
    """Raw observations ``(T, eval_envs, obs)`` of the checkpoint's policy for ``behaviour`` in its env."""
    import jax

    from jaxprior.core import config as cfglib
    from jaxprior.core import rl
    from jaxprior.core.env import vec_reset, vec_step
    from jaxprior.stride import curriculum as C
    from jaxprior.stride.policy import StridePolicy

    cfg = cfglib.from_dict(C.CurriculumConfig, ckpt.metadata["curriculum"])
    setup = C._Setup(cfg)
    names = ckpt.behaviours
    env = setup.env(names[behaviour - 1])
    net = StridePolicy(ckpt.config, behaviour)
    n, t = cfg.eval_envs, steps or cfg.trace_steps

    @jax.jit
    def run(params, stats, key):
        def body(w, _):
            out = net.apply(params, rl.normalize(stats, w.obs))
            w2, _ = vec_step(env, w, out.dist.postprocess(out.dist.mode()), episode_length=cfg.ppo.episode_length)
            return w2, w.obs

        return jax.lax.scan(body, vec_reset(env, key, n), None, length=t)[1]

    return run(ckpt.params, ckpt.obs_stats, jax.random.PRNGKey(seed))


def _trace(argv) -> int:
    import numpy as np

    from jaxprior.stride import analysis, surgery

    p = argparse.ArgumentParser(prog="jaxprior stride trace", description="skill trace of a STRIDE policy checkpoint")
    p.add_argument("checkpoint")
    p.add_argument("--behaviour", type=int, required=True, help="1-based behaviour (slot) to run")
    p.add_argument("--out", required=True, help="FILE.csv or FILE.png (both are written)")
    p.add_argument("--steps", type=int, default=None)
    a = p.parse_args(argv)
    try:
        ck = surgery.load_policy(a.checkpoint)
        if not 1 <= a.behaviour <= ck.behaviour:
            raise ValueError(f"--behaviour must be in [1, {ck.behaviour}] for this checkpoint, got {a.behaviour}")
        if "curriculum" not in ck.metadata:
            raise ValueError(f"{a.checkpoint}: metadata has no 'curriculum' (not written by run_curriculum); cannot rebuild its env")
    except (ValueError, FileNotFoundError) as err:
        print(f"jaxprior stride trace: {err}", file=sys.stderr)
        return 2
    obs = rollout_obs(ck, a.behaviour, a.steps)
    recs, tr = surgery.trace_records(ck, obs, behaviour=a.behaviour)
    out = pathlib.Path(a.out)
    csv_path, png_path = out.with_suffix(".csv"), out.with_suffix(".png")
    analysis.write_records_csv(csv_path, recs)
    analysis.plot_skill_trace(recs, png_path, weights=np.asarray(tr["weights"])[:, 0, : ck.behaviour],
                              slice_names=ck.behaviours)
    segs = analysis.trace_segments(recs)
    print(f"trace: {len(recs)} steps, {len(segs)} segments: " + " → ".join(s["code_name"] for s in segs[:12]))
    print(f"trace: wrote {csv_path} and {png_path}")
    return 0


VERBS = {"train": _train, "adapt": _adapt, "surgery": _surgery, "trace": _trace}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in VERBS:
        got = argv[0] if argv else "nothing"
        print(f"jaxprior stride: expected a verb from {sorted(VERBS)}, got {got}", file=sys.stderr)
        return 2
    return VERBS[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main())
