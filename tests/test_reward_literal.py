"""The `paper-literal` preset's task reward is Eq. 2.7 as printed, R_G = 1 - ||G - B_L|| in metres.

One reset and two steps of the PPO env that `reward train --preset paper-literal` builds
(``experiment.ppo_env_config`` and the experts' engine, as in ``experiment.run``).
"""

import jax
import jax.numpy as jnp
import numpy as np

import experiments
from jaxprior.envs.excavator.env import ExcavatorEnv
from jaxprior.reward import operators
from jaxprior.reward.experiment import ppo_env_config


def test_paper_literal_task_reward_is_one_minus_distance_in_metres():
    cfg = experiments.presets("reward")["paper-literal"]()
    env = ExcavatorEnv(ppo_env_config(cfg), engine=operators.engine_params(cfg.calibration))
    assert env.config.task_reward == "literal" and env.config.goal_bonus == 0.0
    assert env.config.frames_per_step == cfg.frames_per_step == 5
    step = jax.jit(env.step)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    seen = []
    for action in (jnp.asarray([0.0, 1.0, -1.0, 0.5]), jnp.asarray([1.0, 1.0, 1.0, 1.0])):
        state = step(state, action)
        d = float(state.info["bucket_goal_distance"])
        seen.append(d)
        assert float(state.terminated) == 0.0 and float(state.info["physics_failure"]) == 0.0
        # no floor and no division by d0: about -9 per step near the start, 10 m from the goal
        np.testing.assert_allclose(float(state.info["task_reward"]), 1.0 - d, atol=1e-5)
        np.testing.assert_allclose(float(state.reward), 1.0 - d, atol=1e-5)
        assert float(state.reward) < env.config.reward_floor
    assert abs(seen[1] - seen[0]) > 1e-3  # the two steps moved the bucket: two distances checked, not one
    assert 5.0 < seen[0] < 15.0 and abs(env.start_goal_distance - 9.96) < 0.05


def test_paper_literal_help_config_names_the_deviations_it_keeps(capsys):
    from jaxprior.reward import cli

    assert cli.main(["train", "--preset", "paper-literal", "--help-config"], experiments.presets("reward")) == 0
    out = capsys.readouterr().out
    head, table = out.split("RewardExperimentConfig", 1)
    assert head.startswith("preset paper-literal:") and "Deviations it keeps" in head
    for kept in ("n_train_experts", "prior_epochs", "frames_per_step=5", "eval_policy=sample", "ppo.num_envs"):
        assert kept in head, kept
    row = [line for line in table.splitlines() if line.startswith("task_reward ")]
    assert len(row) == 1 and "'literal'" in row[0]  # the key's row in the table holds the preset's value
    assert max(map(len, out.splitlines())) <= 100
