"""Controls for Table 2.6: what an excavator that never moves, and one that moves at random, score.

The prior settings of the 12 Hz ``medium`` run end 4-7 m from the goal, with less power than Task. To read
their torque, power, fuel and infraction columns, this script runs the same PPO env (``medium``'s
``ppo_env_config``: 12 Hz agent, 280 steps, the calibrated engine) under two policies that learned nothing:

* ``idle``: every joystick at 0 (velocity command 0) for the whole episode;
* ``uniform``: each joystick drawn uniformly from [-1, 1] at every agent step.

Each over 16 worlds from the env's start, read at each world's first episode end, as the Table 2.6
evaluation reads a policy (``experiment.EVAL_INFO``). Made ``docs/results/ch2_idle_baseline_20261218.json``.

    PYTHONPATH=. python docs/results/ch2_idle_baseline_20261218.py
"""

import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.reward import medium
from jaxprior.core.rollout import policy_rollout
from jaxprior.envs.excavator.env import ACTION_SIZE, ExcavatorEnv
from jaxprior.reward import operators
from jaxprior.core.commands import ArgumentParser, refuse_overwrite
from jaxprior.reward.experiment import COUNTERS, EVAL_INFO, TABLE_ROWS, ppo_env_config

def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m scripts.ch2.idle_and_random_controls", description=__doc__.splitlines()[0])
    ap.add_argument("out", help="JSON file to write")
    ap.add_argument("--force", action="store_true", help="overwrite an existing OUT")
    args = ap.parse_args(argv)
    refuse_overwrite([args.out], args.force, "OUT")
    cfg = medium()
    env = ExcavatorEnv(ppo_env_config(cfg), engine=operators.engine_params(cfg.calibration))
    length, worlds = cfg.ppo.episode_length, 16
    policies = {
        "idle": lambda obs, key: jnp.zeros((obs.shape[0], ACTION_SIZE)),  # obs: (worlds, observation_size)
        "uniform": lambda obs, key: jax.random.uniform(key, (obs.shape[0], ACTION_SIZE), minval=-1.0, maxval=1.0),
    }
    out = {"config": {"frames_per_step": cfg.frames_per_step, "episode_length": length, "worlds": worlds,
                      "calibration": cfg.calibration}}
    for name, act in policies.items():
        keys = jax.random.split(jax.random.PRNGKey(7), length)
        final = jax.device_get(jax.jit(lambda k, a=act: policy_rollout(
            a, env, k, num_envs=worlds, steps=length, episode_length=length, action_keys=keys,
            final_info=EVAL_INFO)["final"])(jax.random.PRNGKey(1000)))
        row = {key: float(np.mean(final[key])) for key in TABLE_ROWS.values()}
        row["total_infractions"] = float(np.mean(sum(final[f"total_{c}"] for c in COUNTERS)))
        row["final_goal_distance"] = float(np.mean(final["bucket_goal_distance"]))
        row["success_rate"] = float(np.mean(final["success"]))
        out[name] = row
        print(name, {k: round(v, 2) for k, v in row.items()}, flush=True)
    path = pathlib.Path(args.out)
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
