"""A tiny PPO run on the MJX excavator brings the bucket closer to the goal (issue #3 item 9)."""

import jax
import numpy as np
import pytest

from jaxprior.core.ppo import PPOConfig, make_train
from jaxprior.envs.excavator.env import ExcavatorEnv

XLA_OPTIMISED = True  # MJX physics runs ~14x slower at XLA's level 0 (tests/conftest.py)


@pytest.mark.slow
def test_tiny_ppo_reduces_goal_distance():
    # 16 worlds x 32 steps per update, 280-step episodes: 35 updates are exactly 4 episodes per world, all
    # worlds starting together from the start pose, so episode 1 and episode 4 cover the same phases.
    cfg = PPOConfig(num_envs=16, rollout_length=32, total_env_steps=16 * 32 * 35, episode_length=280,
                    num_minibatches=4, update_epochs=4, learning_rate=1e-3, gamma=0.99, entropy_coef=1e-3,
                    policy_hidden=(64, 64), value_hidden=(64, 64), activation="elu", updates_per_chunk=35)
    ppo = make_train(cfg, ExcavatorEnv())
    state = jax.jit(ppo.init)(jax.random.PRNGKey(0))
    _, metrics = ppo.chunk(state, cfg.num_updates)
    reward = np.asarray(metrics["reward"])  # mean task reward 1 - d/d0 per update (Eq. 2.7)
    first, last = reward[:8].mean(), reward[-8:].mean()
    # the goal distance d = d0 (1 - r): the last episode ends up clearly closer on average
    assert np.isfinite(reward).all()
    assert last > first + 0.05, (first, last, reward.round(3))
