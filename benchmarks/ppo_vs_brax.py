"""Our compiled PPO against Brax's own ``brax.training.agents.ppo.train``, side by side in one process.

Same env (Brax ``inverted_pendulum`` by default, same backend), same env-step budget, same number of
parallel worlds, same per-update sample count and minibatching, same MLP widths and optimiser settings.
Reported for both: wall-clock including compilation, steady-state env-steps/s (compilation and evaluations
excluded; for Brax also the rate including its periodic evaluations),
and the final deterministic evaluation return.

Brax 0.14.2 calls ``jax.device_put_replicated``, which jax 0.10 removed; the shim below restores it for
this benchmark only (never in the library).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxprior.envs.quiet_imports import quiet_import


def _shim_brax():
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = lambda x, devices: jax.tree.map(lambda a: jnp.stack([a] * len(devices)), x)


def run_ours(args) -> dict:
    from jaxprior.core.ppo import PPOConfig, make_train
    from jaxprior.envs.brax_envs import BraxEnv

    cfg = PPOConfig(
        num_envs=args.num_envs,
        rollout_length=args.unroll,
        total_env_steps=args.steps,
        episode_length=args.episode_length,
        num_minibatches=args.minibatches,
        update_epochs=args.epochs,
        learning_rate=args.lr,
        gamma=args.gamma,
        entropy_coef=args.entropy,
        policy_hidden=tuple(args.hidden),
        value_hidden=tuple(args.hidden),
        activation="tanh",
        updates_per_chunk=args.updates_per_chunk,
        eval_envs=args.eval_envs,
    )
    ppo = make_train(cfg, BraxEnv(args.env, backend=args.backend))
    t0 = time.perf_counter()
    state = jax.block_until_ready(jax.jit(ppo.init)(jax.random.PRNGKey(args.seed)))
    done, t_first, steps_first = 0, None, 0
    while done < cfg.num_updates:
        n = min(cfg.updates_per_chunk, cfg.num_updates - done)
        state, metrics = ppo.chunk(state, n)
        jax.block_until_ready(metrics)
        done += n
        if t_first is None:  # the first chunk includes compilation
            t_first, steps_first = time.perf_counter(), done * cfg.batch_size
    t_end = time.perf_counter()
    ev = jax.device_get(ppo.evaluate(state, jax.random.PRNGKey(args.seed + 1)))
    steady = (done * cfg.batch_size - steps_first) / (t_end - t_first) if t_end > t_first else float("nan")
    return {
        "env_steps": done * cfg.batch_size,
        "wall_s": t_end - t0,
        "env_steps_per_s_total": done * cfg.batch_size / (t_end - t0),
        "env_steps_per_s_steady": steady,
        "final_eval_return": float(ev["eval_return"]),
        "last_train_episode_return": float(np.asarray(metrics["episode_return"])[-1]),
    }


def run_brax(args) -> dict:
    _shim_brax()
    import functools

    quiet_import("brax.envs")  # without mujoco's Warp notices
    from brax import envs
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as brax_ppo

    env = envs.get_environment(args.env, backend=args.backend)
    samples_per_update = args.num_envs * args.unroll
    mb_traj = samples_per_update // args.unroll // args.minibatches  # trajectories per minibatch
    times, rewards, steps, train_wall = [], [], [], []
    t0 = time.perf_counter()

    def progress(step, metrics):
        times.append(time.perf_counter())
        steps.append(step)
        rewards.append(float(metrics.get("eval/episode_reward", np.nan)))
        train_wall.append(float(metrics.get("training/walltime", np.nan)))

    import flax.linen as nn

    net = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=tuple(args.hidden),
        value_hidden_layer_sizes=tuple(args.hidden),
        activation=nn.tanh,
    )
    brax_ppo.train(
        environment=env,
        num_timesteps=args.steps,
        num_evals=args.brax_evals,
        episode_length=args.episode_length,
        num_envs=args.num_envs,
        learning_rate=args.lr,
        entropy_cost=args.entropy,
        discounting=args.gamma,
        unroll_length=args.unroll,
        batch_size=mb_traj,
        num_minibatches=args.minibatches,
        num_updates_per_batch=args.epochs,
        normalize_observations=True,
        clipping_epsilon=0.2,
        gae_lambda=0.95,
        max_grad_norm=0.5,
        bootstrap_on_timeout=True,
        num_eval_envs=args.eval_envs,
        deterministic_eval=True,
        network_factory=net,
        seed=args.seed,
        progress_fn=progress,
    )
    t_end = time.perf_counter()
    # progress_fn runs after the initial eval (step 0) and after every training epoch. Between the first
    # and the last post-training call: wall-clock rate (excludes compilation, includes Brax's periodic
    # evaluations) and the training-only rate from Brax's own 'training/walltime' (excludes both).
    steady = (steps[-1] - steps[1]) / (times[-1] - times[1]) if len(steps) > 2 else float("nan")
    train_only = (steps[-1] - steps[1]) / (train_wall[-1] - train_wall[1]) if len(steps) > 2 else float("nan")
    return {
        "env_steps": int(steps[-1]),
        "wall_s": t_end - t0,
        "env_steps_per_s_total": steps[-1] / (t_end - t0),
        "env_steps_per_s_steady_incl_evals": steady,
        "env_steps_per_s_steady": train_only,
        "final_eval_return": rewards[-1],
    }


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="inverted_pendulum")
    p.add_argument("--backend", default="generalized")
    p.add_argument("--steps", type=int, default=300_000)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--unroll", type=int, default=32)
    p.add_argument("--minibatches", type=int, default=8)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--entropy", type=float, default=1e-3)
    p.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    p.add_argument("--episode-length", type=int, default=1000)
    p.add_argument("--eval-envs", type=int, default=16)
    p.add_argument("--updates-per-chunk", type=int, default=10)
    p.add_argument("--brax-evals", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    return p


def run(argv=None) -> dict:
    args = parser().parse_args(argv)
    # Brax trains in (num_evals - 1) epochs of whole training steps of num_envs * unroll env steps; round
    # the budget to a multiple of that so both trainers take exactly the same number of env steps.
    quantum = max(args.brax_evals - 1, 1) * args.num_envs * args.unroll
    args.steps = max(1, round(args.steps / quantum)) * quantum
    ours = run_ours(args)
    brax = run_brax(args)
    config = {k: v for k, v in vars(args).items()}
    figures = {
        "jaxprior": ours,
        "brax": brax,
        "steady_speedup_vs_brax": ours["env_steps_per_s_steady"] / brax["env_steps_per_s_steady"],
    }
    from benchmarks.common import write_result

    write_result(f"ppo_vs_brax_{args.env}_{args.backend}", config, figures)
    return figures


if __name__ == "__main__":
    run()
