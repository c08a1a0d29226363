"""The core PPO on a Brax environment: what ``jaxprior ppo train`` and ``make train-ppo`` run.

Not a thesis chapter: the smallest complete application of :mod:`jaxprior.core.ppo` and the run driver
(:func:`jaxprior.core.driver.run_ppo`), used to check the trainer against Brax's own PPO
(``benchmarks/ppo_vs_brax.py``).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, Literal

from jaxprior.core import parallel
from jaxprior.core.config import ConfigError, field
from jaxprior.core.ppo import PPOConfig, make_train
from jaxprior.envs.brax_envs import BraxEnv


@dataclasses.dataclass(frozen=True)
class PPORunConfig:
    """PPO on a Brax environment: what ``jaxprior ppo train`` runs."""

    env: str = field("inverted_pendulum", doc="Brax environment name (brax.envs registry).")
    backend: Literal["generalized", "mjx", "spring", "positional"] = field("generalized", doc="Brax physics backend.")
    seed: int = field(0, doc="PRNG seed of the whole run (init, env resets, sampling).")
    num_devices: int = field(1, doc="Devices to shard the worlds over (0 = all visible devices, 1 = one device; "
                             "docs/multi_device.md); ppo.num_envs must be a multiple of it.", low=0, inert=True)
    checkpoint_every: int = field(1, doc="Save a checkpoint every this many compiled chunks.", low=1, inert=True)
    keep_checkpoints: int = field(3, doc="Checkpoints kept on disk (oldest deleted first).", low=1, inert=True)
    ppo: PPOConfig = field(factory=PPOConfig, doc="PPO hyper-parameters.")

    #: The run's length, which a resume may raise (a finished run continues to the new budget), and its checkpoint
    #: counter. Nothing compiled depends on it except ``ppo.anneal_lr``'s schedule, which then decays over the new
    #: budget (the step size rises again from where the old schedule had brought it).
    RESUME_BUDGET: ClassVar[dict] = {"ppo.total_env_steps": "env_steps"}


def build_ppo(cfg: PPORunConfig, hooks=(), network=None):
    """Create the env, mesh and :class:`~jaxprior.core.ppo.PPO` for a :class:`PPORunConfig`.

    Refuses (:class:`~jaxprior.core.config.ConfigError`) a budget below one PPO iteration, which would otherwise
    run one whole iteration of ``num_envs * rollout_length`` steps silently.
    """
    p = cfg.ppo
    if p.total_env_steps < p.batch_size:
        raise ConfigError(f"ppo.total_env_steps = {p.total_env_steps} is less than one PPO iteration "
                          f"(ppo.num_envs * ppo.rollout_length = {p.batch_size}); expected at least {p.batch_size}")
    mesh = parallel.mesh_for(cfg.num_devices)
    env = BraxEnv(cfg.env, backend=cfg.backend)
    return make_train(cfg.ppo, env, hooks=hooks, network=network, mesh=mesh)
