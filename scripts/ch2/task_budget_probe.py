"""Does the Task-only excavator policy reach the goal, and after how many env steps? (issue #12, point 4)

Task-only PPO (R_G alone, no prior) on the calibrated engine, with the medium preset's PPO except the
knobs on the command line; every ``--eval-every`` env steps the deterministic policy runs one episode in
each of ``--eval-envs`` worlds (the Table 2.6 evaluation, ``reward.experiment.Evaluator``), and one JSON
line per evaluation is appended to ``--out``: success rate, final goal distance, the steps an episode
took, how many ended in a physics failure, and the wall-clock so far.

    python -m scripts.ch2.task_budget_probe --out F.jsonl --episode-length 1400 --task-reward thesis
"""

import functools
import dataclasses
import json
import sys
import time

import jax
import numpy as np

from experiments.reward import medium
from jaxprior.core.commands import ArgumentParser
from jaxprior.core.ppo import make_train
from jaxprior.core.rollout import policy_rollout
from jaxprior.envs.excavator.env import ExcavatorConfig, ExcavatorEnv
from jaxprior.reward import operators

def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m scripts.ch2.task_budget_probe", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=400_000)
    ap.add_argument("--eval-every", type=int, default=49_152)
    ap.add_argument("--eval-envs", type=int, default=16)
    ap.add_argument("--episode-length", type=int, default=280)
    ap.add_argument("--task-reward", default="normalised", choices=("normalised", "thesis"))
    ap.add_argument("--reward-floor", type=float, default=-1.0)
    ap.add_argument("--no-goal-termination", action="store_true", help="ExcavatorConfig(goal_terminates=False)")
    ap.add_argument("--goal-bonus", type=float, default=0.0, help="ExcavatorConfig.goal_bonus (reward on reaching the goal)")
    ap.add_argument("--anneal-lr", action="store_true", help="PPOConfig.anneal_lr (step size decays linearly to 0)")
    ap.add_argument("--value-lr", type=float, default=None, help="PPOConfig.value_learning_rate (critic step size; thesis 1e-3)")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--minibatches", type=int, default=8)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--reward-scale", type=float, default=1.0)
    ap.add_argument("--eval-sample", action="store_true", help="also evaluate the policy acting as in training "
                    "(sampled actions, not the mode): sample_* fields")
    ap.add_argument("--frames-per-step", type=int, default=1, help="ExcavatorConfig.frames_per_step (60 Hz frames per action; thesis code: 5)")
    args = ap.parse_args(argv)

    env = ExcavatorEnv(ExcavatorConfig(task_reward=args.task_reward, reward_floor=args.reward_floor,
                                    goal_terminates=not args.no_goal_termination, goal_bonus=args.goal_bonus,
                                    frames_per_step=args.frames_per_step), engine=operators.engine_params("thesis"))
    cfg = dataclasses.replace(medium().ppo, num_envs=args.num_envs, num_minibatches=args.minibatches,
                              learning_rate=args.lr, gamma=args.gamma, reward_scale=args.reward_scale, anneal_lr=args.anneal_lr, value_learning_rate=args.value_lr, episode_length=args.episode_length,
                              total_env_steps=args.steps)
    ppo = make_train(cfg, env)
    per_update = cfg.num_envs * cfg.rollout_length
    chunk = max(1, args.eval_every // per_update)
    keys = ("bucket_goal_distance", "success", "physics_failure")


    @functools.partial(jax.jit, static_argnames="sample")
    def evaluate(params, stats, key, sample=False):
        if sample:  # the policy as it acts in training: one sampled action per world and step
            act = lambda obs, k: ppo.act(params, stats, obs, k)  # noqa: E731
        else:
            act = lambda obs, _k: ppo.act(params, stats, obs)  # noqa: E731  (the policy's mode)
        action_keys = jax.random.split(jax.random.fold_in(key, 1), cfg.episode_length) if sample else None
        out = policy_rollout(act, env, key, num_envs=args.eval_envs, steps=cfg.episode_length,
                             episode_length=cfg.episode_length, action_keys=action_keys, final_info=keys)
        return out["final"], out["length"]


    def sample_row(state):
        final, length = jax.device_get(evaluate(state.params, state.obs_stats, jax.random.PRNGKey(2000 + args.seed), sample=True))
        return {"sample_success_rate": float(np.mean(final["success"])),
                "sample_final_goal_distance": float(np.mean(final["bucket_goal_distance"])),
                "sample_episode_steps": float(np.mean(length))}


    state = jax.jit(ppo.init)(jax.random.PRNGKey(args.seed))
    t0, updates = time.perf_counter(), 0
    while updates < cfg.num_updates:
        n = min(chunk, cfg.num_updates - updates)
        state, metrics = ppo.chunk(state, n)
        updates += n
        final, length = jax.device_get(evaluate(state.params, state.obs_stats, jax.random.PRNGKey(1000 + args.seed)))
        row = {"seed": args.seed, "env_steps": updates * per_update, "wall_s": round(time.perf_counter() - t0, 1),
               "success_rate": float(np.mean(final["success"])),
               "final_goal_distance": float(np.mean(final["bucket_goal_distance"])),
               "min_goal_distance": float(np.min(final["bucket_goal_distance"])),
               "episode_steps": float(np.mean(length)),
               "physics_failure_rate": float(np.mean(final["physics_failure"])),
               **(sample_row(state) if args.eval_sample else {}),
               "train_episode_return": float(np.asarray(metrics["episode_return"])[-1]),
               **{f"train_{k}": float(np.asarray(metrics[k])[-1]) for k in ("value_loss", "grad_norm", "entropy") if k in metrics},
               "config": {"episode_length": cfg.episode_length, "task_reward": args.task_reward, "reward_floor": args.reward_floor,
                          "goal_terminates": not args.no_goal_termination, "goal_bonus": args.goal_bonus,
                          "frames_per_step": args.frames_per_step,
                          "anneal_lr": cfg.anneal_lr, "num_envs": cfg.num_envs,
                          "lr": cfg.learning_rate, "value_lr": cfg.value_learning_rate, "gamma": cfg.gamma, "reward_scale": cfg.reward_scale}}
        if row["physics_failure_rate"] > 0:  # keep the policy whose evaluation diverged, to replay it
            flat = {jax.tree_util.keystr(k): np.asarray(v) for k, v in
                    jax.tree_util.tree_leaves_with_path((state.params, state.obs_stats))}
            np.savez(f"{args.out}.failure_{row['env_steps']}.npz", **flat)
        print(json.dumps(row), flush=True)
        with open(args.out, "a") as f:
            f.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
