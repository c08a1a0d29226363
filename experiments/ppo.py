"""Presets for the core PPO on Brax environments (``jaxprior ppo train --preset NAME``).

* ``cpu``: inverted_pendulum, 64 worlds, 300k env steps — learns to balance (return ~1000) in a few
  minutes on 2 CPU cores.
* ``gpu``: the same task at GPU scale (2048 worlds, Brax's published inverted_pendulum settings:
  unroll 5, discount 0.97, 32 minibatches, 4 epochs, reward scaling 10, entropy 1e-2).
"""

from jaxprior.core.ppo import PPOConfig
from jaxprior.brax_ppo.experiment import PPORunConfig


def cpu() -> PPORunConfig:
    """inverted_pendulum, 64 worlds, 300k env steps: learns to balance (return ~1000) in minutes on 2 CPU cores."""
    return PPORunConfig(
        env="inverted_pendulum",
        ppo=PPOConfig(
            num_envs=64,
            rollout_length=32,
            total_env_steps=300_000,
            episode_length=1000,
            num_minibatches=8,
            update_epochs=4,
            learning_rate=1e-3,
            gamma=0.99,
            entropy_coef=1e-3,
            updates_per_chunk=10,
        ),
    )


def gpu() -> PPORunConfig:
    """inverted_pendulum at GPU scale: 2048 worlds, 2M env steps, Brax's published settings for the task."""
    return PPORunConfig(
        env="inverted_pendulum",
        ppo=PPOConfig(
            num_envs=2048,
            rollout_length=5,
            total_env_steps=2_000_000,
            episode_length=1000,
            num_minibatches=32,
            update_epochs=4,
            learning_rate=3e-4,
            gamma=0.97,
            entropy_coef=1e-2,
            reward_scale=10.0,
            policy_hidden=(32, 32, 32, 32),
            value_hidden=(256, 256, 256, 256, 256),
            activation="swish",
            updates_per_chunk=20,
        ),
    )


PRESETS = {"cpu": cpu, "gpu": gpu}
