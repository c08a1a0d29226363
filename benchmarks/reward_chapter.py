"""Chapter 2 on one device: the cost of each phase and the projected wall-clock of the ``paper`` preset.

Three measurements, each of the real code path of ``jaxprior reward train`` (:mod:`jaxprior.reward.experiment`):

1. **dataset**: :func:`jaxprior.reward.operators.make_dataset` for ``--operators`` sessions (all operators
   run as one batch of MJX worlds), wall-clock including compilation;
2. **priors**: :func:`jaxprior.reward.kl_reward.fit_expert_prior` for 2 and for ``--prior-epochs`` epochs
   (the preset's batch, step size and window stride); both fits compile alike, so their difference gives the
   seconds per epoch, projected to the preset's epochs;
3. **PPO**: the compiled PPO iteration with the learned reward in the loop (``RewardPriorHook``, setting
   ``dynamic_safety``; every setting computes both LSTM-VAE and infraction-VAE posteriors per world and
   step, since all four log both terms) and, as the reference, PPO on the bare env with no hook — steady env-steps/s over ``--ppo-updates`` iterations at
   ``--num-envs`` worlds (compilation excluded, reported apart), on the preset's env (its ``frames_per_step``
   and goal bonus: an env step is an agent step of that many 60 Hz frames).

The projection for the preset: dataset + priors (measured s/epoch × epochs) + one compile + settings ×
seeds × total_env_steps / steady rate (all runs share one compiled PPO iteration, as
:func:`jaxprior.reward.experiment.run` does). Checkpointing and evaluation are not included. It is a
projection from measured rates, labelled as such; with ``--dataset`` the dataset term is only its load time.

Usage: ``python -m benchmarks.reward_chapter [--preset paper|cpu] [--num-envs 4096] [--prior-epochs 3]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import jax
import numpy as np


def ppo_rate(prior, setting: str, cfg, ppo_cfg, updates: int, seed: int) -> dict:
    from jaxprior.core.ppo import make_train
    from jaxprior.envs.excavator.env import ExcavatorEnv
    from jaxprior.reward.experiment import ppo_env_config, prior_hook

    env = ExcavatorEnv(ppo_env_config(cfg))
    hooks = [] if setting == "none" else [prior_hook(prior, cfg, env, setting)]  # as reward train builds it
    ppo = make_train(ppo_cfg, env, hooks=hooks)
    state = jax.block_until_ready(jax.jit(ppo.init)(jax.random.PRNGKey(seed)))
    t0 = time.perf_counter()
    state, m = ppo.chunk(state, 1)  # compiles the 1-iteration chunk
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    fn = jax.jit(lambda s: ppo.scan_updates(s, updates)).lower(state).compile()
    state, m = jax.block_until_ready(fn(state))  # warm-up of the timed function
    t1 = time.perf_counter()
    state, m = jax.block_until_ready(fn(state))
    wall = time.perf_counter() - t1
    steps = updates * ppo_cfg.batch_size
    return {"setting": setting, "compile_s": compile_s, "timed_updates": updates, "timed_env_steps": steps,
            "timed_s": wall, "env_steps_per_s": steps / wall,
            "finite": bool(np.isfinite(np.asarray(m["episode_return"])).all())}


def run(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="", help="experiments/reward.py preset whose wall-clock is projected "
                   "(default: paper on a GPU, cpu otherwise)")
    p.add_argument("--num-envs", type=int, default=0, help="PPO worlds (0: the preset's)")
    p.add_argument("--ppo-updates", type=int, default=10, help="PPO iterations in the timed call")
    p.add_argument("--operators", type=int, default=0, help="operators to simulate (0: the preset's)")
    p.add_argument("--prior-epochs", type=int, default=12, help="epochs of the longer timed fit (a 2-epoch fit is the "
                   "other); projected to the preset's")
    p.add_argument("--dataset", default="", help="reuse this dataset directory instead of generating one (dataset_s is then its load time)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.prior_epochs < 3 or args.ppo_updates < 1:
        raise SystemExit(f"reward_chapter: --prior-epochs must be >= 3 and --ppo-updates >= 1, got {vars(args)}")
    import dataclasses

    from experiments import get as get_preset
    from jaxprior.reward import kl_reward, operators
    from jaxprior.reward.dataset import split_experts

    if not args.preset:
        args.preset = "cpu" if jax.devices()[0].platform == "cpu" else "paper"
    cfg = get_preset("reward", args.preset)
    ppo_cfg = cfg.ppo if not args.num_envs else dataclasses.replace(cfg.ppo, num_envs=args.num_envs)
    figures: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        if args.dataset:
            from jaxprior.reward.dataset import load_dataset

            dataset = load_dataset(args.dataset)
        else:
            dataset = operators.make_dataset(tmp, operators=args.operators or cfg.operators, seed=args.seed, progress=False)
        figures["dataset_s"] = time.perf_counter() - t0
        figures["dataset"] = operators.dataset_summary(dataset)
        print(f"dataset: {figures['dataset_s']:.1f} s {figures['dataset']}", flush=True)
        split = split_experts(dataset, cfg.n_train_experts, seed=args.seed)
        dataset = dataset.at_rate(cfg.frames_per_step)  # the preset's agent rate, as reward train fits them
        # Each fit compiles its own epoch function, so two fits of different lengths pay the same compile and
        # their difference is the cost of the extra epochs.
        short, long_ = 2, max(args.prior_epochs, 3)
        times = []
        for epochs in (short, long_):
            t = time.perf_counter()
            prior, _ = kl_reward.fit_expert_prior(dataset, split, key=jax.random.PRNGKey(args.seed), epochs=epochs,
                                                  batch_size=cfg.prior_batch_size, lr=cfg.prior_lr, stride=cfg.prior_stride)
            times.append(time.perf_counter() - t)
        per_epoch = (times[1] - times[0]) / (long_ - short)
        figures["prior"] = {f"{short}_epoch_fit_s": times[0], f"{long_}_epoch_fit_s": times[1], "s_per_epoch": per_epoch,
                            "projected_s": times[0] + per_epoch * (cfg.prior_epochs - short),
                            "valid": per_epoch > 0}
        if per_epoch <= 0:
            print("priors: the longer fit was not slower (noise dominates); use a larger --prior-epochs", flush=True)
        print(f"priors: {figures['prior']}", flush=True)
    figures["ppo"] = {}
    for setting in ("none", "dynamic_safety"):
        figures["ppo"][setting] = ppo_rate(prior, setting, cfg, ppo_cfg, args.ppo_updates, args.seed)
        print(f"ppo {setting}: {figures['ppo'][setting]}", flush=True)
    runs = len(cfg.settings) * len(cfg.seeds)
    rate = figures["ppo"]["dynamic_safety"]["env_steps_per_s"]
    compile_s = figures["ppo"]["dynamic_safety"]["compile_s"]  # once: all runs share one compiled iteration
    ppo_s = compile_s + runs * ppo_cfg.total_env_steps / rate
    figures["projection"] = {
        "preset": args.preset, "runs": runs, "env_steps_per_run": ppo_cfg.total_env_steps, "num_envs": ppo_cfg.num_envs,
        "frames_per_step": cfg.frames_per_step,
        "ppo_s": ppo_s, "dataset_s": figures["dataset_s"], "dataset_generated": not args.dataset,
        "total_s": figures["dataset_s"] + figures["prior"]["projected_s"] + ppo_s,
        "note": "projection from the measured rates above, not a timed end-to-end run",
    }
    print(f"projection: {figures['projection']}", flush=True)
    from benchmarks.common import write_result

    write_result("reward_chapter", vars(args), figures)
    return figures


if __name__ == "__main__":
    run()
