"""DART vs uniform random vs our PPO on JAX-native MinAtar games at the same env steps (issue #37, point 5).

Not yet run end to end (``docs/results/ch3_minatar_20261225.md``).

``python -m scripts.ch3.minatar_study --out DIR --games MinAtar-Breakout MinAtar-Asterix --seeds 0 1 2
[--epochs N] [key=value ...]`` runs, per game and seed:

* **DART**: :func:`jaxprior.dart.experiment.train` at the ``minatar`` preset (``experiments/dart.py``) with the
  ``key=value`` overrides (the real trainer: whole epochs compiled, :meth:`DartAgent.run_epochs`), its final
  test-mode score (mean over ``eval_episodes`` first episodes) and its ``metrics.jsonl`` (the curve);
* **random**: the mean return of 100 first episodes of a uniform-random policy
  (:func:`jaxprior.dart.jax_env.random_returns`);
* **PPO**: :func:`jaxprior.core.ppo.make_train` on the same env through the Env protocol, an MLP on the flat
  frame, with as many env steps as DART collected; its score is the mean return of 16 first episodes of the
  stochastic policy (``ppo.evaluate(..., deterministic=False)``).

Writes ``DIR/dart.csv``, ``DIR/random.csv``, ``DIR/ppo.csv`` (``game,seed,score``, the format
:func:`jaxprior.eval.metrics.load_scores_csv` reads), ``DIR/runs/<game>_s<seed>/`` (DART's run directories)
and ``DIR/study.json`` (configs, timings). A (game, seed) whose three rows are already in the CSVs is skipped,
so an interrupted study continues where it stopped.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import pathlib
import sys
import time

import jax
import numpy as np


def ppo_config(game: str, env_steps: int):
    """Our PPO settings for a MinAtar game (untuned, chosen here): 64 worlds x 128 steps, 4 epochs x 8
    minibatches, lr 5e-4, γ = 0.99, λ = 0.95, entropy 0.01, a (256, 256) ReLU MLP on the flat 0/1 frame."""
    from jaxprior.core.ppo import PPOConfig
    from jaxprior.envs import minatar

    return PPOConfig(num_envs=64, rollout_length=128, total_env_steps=max(env_steps, 64 * 128),
                     episode_length=minatar.episode_length(game), num_minibatches=8, update_epochs=4,
                     learning_rate=5e-4, gamma=0.99, gae_lambda=0.95, entropy_coef=0.01, normalize_obs=False,
                     policy_hidden=(256, 256), value_hidden=(256, 256), activation="relu", updates_per_chunk=1)


def run_ppo(game: str, seed: int, env_steps: int) -> tuple[float, float]:
    from jaxprior.core.ppo import make_train
    from jaxprior.envs import minatar

    cfg = ppo_config(game, env_steps)
    ppo = make_train(cfg, minatar.make(game))
    t0 = time.perf_counter()
    state, _ = jax.jit(ppo.train)(jax.random.PRNGKey(seed))
    out = ppo.evaluate(state, jax.random.PRNGKey(seed + 99), num_envs=16, deterministic=False)
    return float(out["eval_return"]), time.perf_counter() - t0


def _done(path: pathlib.Path) -> set[tuple[str, int]]:
    if not path.exists():
        return set()
    with open(path) as f:
        return {(r["game"], int(r["seed"])) for r in csv.DictReader(f)}


def _append(path: pathlib.Path, game: str, seed: int, score: float) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(["game", "seed", "score"])
        w.writerow([game, seed, repr(float(score))])


def main(argv=None) -> int:
    from experiments import dart as presets
    from jaxprior.core import config as cfglib
    from jaxprior.dart import experiment, jax_env
    from jaxprior.envs import minatar

    ap = argparse.ArgumentParser(prog="python -m scripts.ch3.minatar_study", description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--games", nargs="+", default=["MinAtar-Breakout", "MinAtar-Asterix", "MinAtar-Freeway"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--skip-ppo", action="store_true")
    ap.add_argument("overrides", nargs="*", help="key=value overrides of the minatar preset")
    args = ap.parse_args(argv)
    bad = [g for g in args.games if g not in minatar.GAMES]
    if bad:
        print(f"minatar_study: expected games from {list(minatar.GAMES)}, got {bad}", file=sys.stderr)
        return 2
    try:
        base = cfglib.override(presets.minatar(), args.overrides)
    except (cfglib.ConfigError, ValueError) as e:
        print(f"minatar_study: {e}", file=sys.stderr)
        return 2
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    info_path = out / "study.json"
    info = json.loads(info_path.read_text()) if info_path.exists() else {"runs": {}}
    info["preset_overrides"] = args.overrides
    info["device"] = str(jax.devices()[0])
    for game in args.games:
        for seed in args.seeds:
            name = f"{game}_s{seed}"
            cfg = dataclasses.replace(base, game=game, seed=seed, tensorboard=False)
            if (game, seed) not in _done(out / "dart.csv"):
                t0 = time.perf_counter()
                summary = experiment.train(cfg, out / "runs" / name, show_progress=False,
                                           resume=(out / "runs" / name / "checkpoints").is_dir())
                _append(out / "dart.csv", game, seed, summary["eval_mean"])
                info["runs"].setdefault(name, {})["dart"] = {"score": summary["eval_mean"],
                                                             "env_steps": summary["env_steps"],
                                                             "wall_s": time.perf_counter() - t0}
            steps = cfg.epochs and min(cfg.epochs, cfg.collect_epochs) * cfg.collect_steps * cfg.num_envs
            if (game, seed) not in _done(out / "random.csv"):
                r = jax_env.random_returns(minatar.make(game), 100, minatar.episode_length(game),
                                           jax.random.PRNGKey(10_000 + seed))
                _append(out / "random.csv", game, seed, float(np.mean(np.asarray(r))))
            if not args.skip_ppo and (game, seed) not in _done(out / "ppo.csv"):
                score, wall = run_ppo(game, seed, steps)
                _append(out / "ppo.csv", game, seed, score)
                info["runs"].setdefault(name, {})["ppo"] = {"score": score, "env_steps": steps, "wall_s": wall}
            info_path.write_text(json.dumps(info, indent=1))
            print(f"{name} done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
