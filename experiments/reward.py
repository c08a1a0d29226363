"""Presets for thesis chapter 2 (``jaxprior reward train --preset NAME``, ``make train-reward``).

* ``cpu``: the whole pipeline in minutes on 2 CPU cores — 40 operator sessions, priors for 20 epochs on
  every 2nd window, the four reward settings × 2 seeds of short PPO runs.
* ``medium``: the chapter's claims at a budget the 2-core CPU can run — 200 operators (about 40 experts),
  priors on 20 of them (the other experts and every novice are held out), 5 PPO seeds per setting of
  65,536 agent steps each (327,680 frames of 60 Hz), staggered episode starts. The agent is the thesis code's
  **12 Hz agent** (``frames_per_step=5``, 280-step episodes of 23.3 s); the priors are fitted on the sessions
  resampled to that rate (150 epochs). Deviations: the absorbing-goal bonus ``goal_bonus=100`` with
  ``ppo.reward_scale=0.1`` (``scale_hook_rewards`` keeps Eq. 2.6's weights); the goal absorbing for the enabled
  prior terms too (``goal_bonus_priors``: the goal step also pays 100 per enabled term, so that finishing
  forfeits no prior reward in any setting; RewardPriorHook's docstring); and the policies evaluated by their
  sampled actions (``eval_policy=sample``: the mode hovers just outside the 0.3 m goal tolerance while the
  sampled policy finishes). Every run's ``summary.json`` holds the config it was made with.
* ``paper-literal``: ``medium`` with Eq. 2.1-2.9 and §2.2.5 as printed — the task reward R_G = 1 − d in
  metres (Eq. 2.7, ``task_reward=literal``, not floored), no decoder-input dropout, no level-skip term, β_I = 1
  and no count grid in the infraction VAE, the KL reward R = 1 − KL (no scale κ, no clip), w_D = w_S = 1
  (Eq. 2.6), actor 3e-4 / critic 1e-3, a 2-layer ELU MLP, no goal bonus, reward scale 1, and the thesis' budget
  of 500 episodes of 280 steps (140,000 agent steps) per policy. Beside ``medium`` it is the ablation of our
  deviations (docs/results/ch2_*). The deviations it keeps are listed in :func:`paper_literal`'s docstring
  (and by ``jaxprior reward train --preset paper-literal --help-config``). Until 2026-12-25 this preset kept
  our normalised R_G = 1 − d/d₀ (floored at −1), about 10× weaker against the prior terms than Eq. 2.7; the
  results made with it, or with its deviations one at a time on ``medium``, say so in a dated correction
  (docs/results/ch2_paper_literal_20261218.md, ch2_single_deviation_20261218*.md).
* ``demo``: ``make demo``'s smallest honest size: 24 operators, priors on 2 experts for 5 epochs, Task and
  Dynamic+Safety for 2 PPO updates each (one seed). It shows every phase running, not the chapter's claims.
* ``paper``: the thesis' settings (§2.2.5): priors for 1000 epochs, batch 8, Adam 1e-4 on every window;
  PPO with a 2-layer ELU MLP, lr 3e-4; 5 seeds; GPU-sized world count and budget. The thesis' "280 steps
  per episode" were steps of its released code, which advanced 5 simulator frames (60 Hz) per action, i.e.
  23.3 s: the preset is that 12 Hz agent (``frames_per_step=5``, 280 steps; the priors read the sessions at
  the same rate), 4M agent steps per run (20M frames). 280 steps at 60 Hz (4.7 s) are less than our simulated experts
  need (median 382 frames).
  (The thesis used separate actor/critic step sizes, 3e-4 / 1e-3; this preset uses 3e-4 for both, and
  ``paper-literal`` sets the critic's 1e-3 through ``ppo.value_learning_rate``.)
  Staggered episode starts (``ppo.stagger_starts``) keep 4096 worlds from resetting together, which made
  the cpu preset's Fig. 2.12 curves saw-tooth; ``--set ppo.stagger_starts=true`` turns it on for ``cpu``
  (off there so its committed figures in docs/results/ch2_cpu.md stay reproducible).
"""

import dataclasses

from jaxprior.core.ppo import PPOConfig
from jaxprior.reward.experiment import RewardExperimentConfig
from jaxprior.reward.kl_reward import RewardConfig
from jaxprior.reward.models import DynamicsVAEConfig, InfractionVAEConfig

#: §2.2.5: "the networks are trained for 500 episodes" of at most 280 steps.
THESIS_EPISODES = 500


def cpu() -> RewardExperimentConfig:
    """Whole pipeline in minutes on 2 CPU cores: 40 operators, 20 prior epochs, 4 settings x 2 seeds of short PPO."""
    return RewardExperimentConfig(
        operators=40,
        prior_epochs=20,
        prior_stride=2,
        seeds=(0, 1),
        eval_envs=16,
        ppo=PPOConfig(num_envs=64, rollout_length=32, total_env_steps=65_536, episode_length=280,
                      num_minibatches=8, update_epochs=4, learning_rate=3e-4, gamma=0.99, entropy_coef=1e-3,
                      policy_hidden=(64, 64), value_hidden=(64, 64), activation="elu", updates_per_chunk=4),
    )


def medium() -> RewardExperimentConfig:
    """The chapter's claims on 2 CPU cores: 200 operators, priors on 20 experts, 4 settings x 5 seeds of a 12 Hz agent."""
    return RewardExperimentConfig(
        operators=200,
        n_train_experts=20,
        prior_epochs=150,
        prior_stride=1,
        seeds=(0, 1, 2, 3, 4),
        eval_envs=16,
        eval_policy="sample",
        frames_per_step=5,
        goal_bonus=100.0,
        goal_bonus_priors=True,
        ppo=PPOConfig(num_envs=64, rollout_length=32, total_env_steps=65_536, episode_length=280,
                      num_minibatches=8, update_epochs=4, learning_rate=3e-4, gamma=0.99, entropy_coef=1e-3,
                      policy_hidden=(64, 64), value_hidden=(64, 64), activation="elu", updates_per_chunk=4,
                      stagger_starts=True, reward_scale=0.1, scale_hook_rewards=True),
    )


def paper_literal() -> RewardExperimentConfig:
    """The medium preset with Eq. 2.1-2.9 as printed: R_G = 1 - d, no dropout, no level skip, beta_I = 1, R = 1 - KL, critic 1e-3.

    As printed in the thesis: R_G = 1 - ||G - B_L|| in metres (Eq. 2.7, task_reward=literal, no floor), R = R_G +
    R_D + R_S (Eq. 2.6, w_D = w_S = 1), R_D = R_S = 1 - KL (Eq. 2.8-2.9, reward.form=literal), the VAE losses of
    Eq. 2.1-2.4 (no decoder-input dropout, no level-skip term, beta_I = 1, no count grid), PPO with a 2-layer ELU
    MLP, actor 3e-4 and critic 1e-3 (ppo.value_learning_rate), 500 episodes of 280 steps (140,000 agent steps),
    the episode ending at the goal with no bonus, reward scale 1.

    Deviations it keeps (each also a key of --help-config):
    - simulator and operators: our MuJoCo excavator (envs/excavator; physics=auto runs MuJoCo's C engine on a
      CPU, MJX elsewhere) and 200 simulated operators (operators, calibration=thesis) instead of Vortex and
      40 students; priors trained on 20 experts (n_train_experts;
      thesis: 5) for 150 epochs (prior_epochs; thesis: 1000), every window (prior_stride=1);
    - PPO details the thesis does not print, ours: 64 worlds (ppo.num_envs), 32-step rollouts, 8 minibatches,
      4 epochs, gamma 0.99, GAE lambda 0.95, clip 0.2, entropy 1e-3, 64 units per layer, observation and
      advantage normalisation, staggered episode starts (ppo.stagger_starts);
    - the agent acts every 5 frames of 60 Hz (frames_per_step=5, the rate of the thesis' released code; the text
      gives only the simulator's 60 Hz);
    - the episode also ends on a physics failure (a diverged simulation), which under R_G = 1 - d also ends
      the negative task reward;
    - evaluation: one episode in each of 16 worlds with sampled actions (eval_policy=sample; the thesis does
      not say which);
    - the actor's Gaussian is squashed to [-1, 1] by tanh (ppo.distribution=tanh_gaussian; the thesis says only
      that actions lie in [-1, 1]).
    """
    base = medium()
    return dataclasses.replace(
        base,
        dynamics=DynamicsVAEConfig(decoder_input_dropout=0.0, level_skip=False),
        infraction=InfractionVAEConfig(beta=1.0, grid_max=0),
        reward=RewardConfig(form="literal"),
        task_reward="literal",
        goal_bonus=0.0,
        goal_bonus_priors=False,
        ppo=dataclasses.replace(base.ppo, learning_rate=3e-4, value_learning_rate=1e-3, total_env_steps=THESIS_EPISODES * 280,
                                reward_scale=1.0, scale_hook_rewards=False),
    )


def paper() -> RewardExperimentConfig:
    """The thesis' settings (§2.2.5): 1000 prior epochs, 5 seeds, 4096 worlds, a 12 Hz agent, 280-step episodes, 4M agent steps (20M frames) per PPO run."""
    return RewardExperimentConfig(
        operators=40,
        prior_epochs=1000,
        prior_batch_size=8,
        prior_lr=1e-4,
        prior_stride=1,
        seeds=(0, 1, 2, 3, 4),
        eval_envs=256,
        frames_per_step=5,
        ppo=PPOConfig(num_envs=4096, rollout_length=32, total_env_steps=4_000_000, episode_length=280,
                      num_minibatches=32, update_epochs=4, learning_rate=3e-4, gamma=0.99, entropy_coef=1e-3,
                      policy_hidden=(64, 64), value_hidden=(64, 64), activation="elu", updates_per_chunk=10,
                      stagger_starts=True),
    )


def demo() -> RewardExperimentConfig:
    """make demo's size: 24 operators, priors on 2 experts for 5 epochs, Task and Dynamic+Safety for 2 PPO updates."""
    return RewardExperimentConfig(
        operators=24,
        n_train_experts=2,
        prior_epochs=5,
        prior_stride=4,
        settings=("task", "dynamic_safety"),
        seeds=(0,),
        eval_envs=4,
        bootstrap=200,
        ppo=PPOConfig(num_envs=16, rollout_length=32, total_env_steps=1024, episode_length=280, num_minibatches=4,
                      update_epochs=2, learning_rate=3e-4, gamma=0.99, entropy_coef=1e-3, policy_hidden=(32, 32),
                      value_hidden=(32, 32), activation="elu", updates_per_chunk=2),
    )


PRESETS = {"cpu": cpu, "medium": medium, "paper-literal": paper_literal, "paper": paper, "demo": demo}
