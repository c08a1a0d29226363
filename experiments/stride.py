"""Presets for thesis chapter 4 (``jaxprior stride train --preset NAME``, ``make train-stride``).

* ``cpu``: two short behaviours (Run, then Walk) of the Order-1 curriculum on the Brax MJX humanoid, all
  three methods (STRIDE, AMP from scratch, the fine-tuned MLP; ``methods=...`` adds Composite Motion,
  ``composite_motion``, which ``make train-stride-adapt`` runs for Table 4.2), in about five minutes on 2 CPU
  cores: 16 worlds, 64-step episodes, tiny networks, a cap
  of 150 PPO iterations per behaviour. What it measures is *balance*, not style: a behaviour succeeds
  once the trailing 5-iteration mean of PPO's ``episode_length`` (each world's last finished episode)
  is at least 0.9 × 64 steps, from iteration 10 on (``survival_threshold`` in
  :func:`jaxprior.stride.curriculum.success_step`). Style and task rewards are recorded and reported,
  but not required (below). A behaviour that misses
  the criterion is reported at the cap, censored.

  Balance, because at this budget neither of the other two moves measurably: once the discriminator has
  trained, no policy's style reward comes back to a threshold that means "looks like the reference" (0.357:
  D >= 0.3 on agent windows, or 0.105), and the heading task reward of a humanoid standing still,
  E[exp(-0.25 v*^2)] = 0.669 per step for v* ~ U[0.5, 2] m/s, is within noise of every run's. The episode
  length does move, from about 22 steps (the humanoid falls) to about 64 (it stays up). D's input is
  normalised with running statistics of agent and reference windows (``amp.normalizer = "running"``, AMP's
  practice; :mod:`jaxprior.stride.amp`). The calibration runs behind these numbers are
  docs/results/ch4_cpu.md and docs/results/ch4_style_criterion_20261217.md.
* ``paper``: the eight behaviours of §4.5.1 with Table 4.1 (H = 8, N_env = 512, B = 256, E = 5, lr 1e-4,
  α_D = 1e-5, γ = λ = 0.95, 2500 epochs, d_c = 128, r_min = -1) and Alg. 4.1 sizes (:func:`paper_stride_config`),
  for a GPU, with ``style_from_below`` (a style threshold is reached only from below). ``--order 2`` (``jaxprior stride train``, :mod:`jaxprior.stride.cli`) switches to curriculum.ORDER_2.

The Table 4.1 / Alg. 4.1 values per component are the functions :func:`paper_ppo_config`,
:func:`paper_amp_config`, :func:`paper_stride_config` and :func:`paper_task_env_config` (each takes overrides).
"""

from typing import Any

from jaxprior.core.ppo import PPOConfig
from jaxprior.stride.amp import AMPConfig
from jaxprior.stride.curriculum import ORDER_1, CurriculumConfig
from jaxprior.stride.policy import StrideConfig
from jaxprior.stride.task_env import FRAME_SIZE, TaskEnvConfig


def paper_ppo_config(**overrides: Any) -> PPOConfig:
    """PPO hyper-parameters of Table 4.1.

    H = 8 steps × N_env = 512 worlds = 4096 transitions per iteration, mini-batches of B = 256
    (16 per epoch), E = 5 epochs, actor/critic learning rate 1e-4, γ = 0.95, λ = 0.95, and 2500 "max
    training epochs" read as 2500 PPO iterations (total 2500 × 4096 env steps). The discriminator
    learning rate (1e-5) and the termination reward (−1) of the same table belong to the AMP hook and
    the environment (:func:`paper_amp_config`, :func:`paper_task_env_config`), not to PPO.
    """
    values = dict(num_envs=512, rollout_length=8, num_minibatches=16, update_epochs=5, learning_rate=1e-4,
                  gamma=0.95, gae_lambda=0.95, total_env_steps=2500 * 512 * 8)
    values.update(overrides)
    return PPOConfig(**values)


def paper_amp_config(**overrides: Any) -> AMPConfig:
    """Table 4.1 (α_D = 1e-5, B = 256, 5 epochs × 16 minibatches = 80 steps) and AMP's network, penalty,
    weights, buffer and running input normalisation (Peng et al. 2021)."""
    values = dict(hidden=(1024, 512), activation="relu", loss="bce", gradient_penalty=10.0, learning_rate=1e-5,
                  batch_size=256, disc_steps=80, buffer_size=100_000, replay_fraction=0.5, task_weight=0.5,
                  style_weight=0.5, normalizer="running")
    values.update(overrides)
    return AMPConfig(**values)


def paper_stride_config(frame_size: int, goal_size: int, action_size: int, **overrides: Any) -> StrideConfig:
    """Alg. 4.1 / Table 4.1 sizes: h ∈ R^256, z_state, z_task ∈ R^128, d_c = 128, 16 codes per behaviour,
    8 behaviour slots, union query, and each new behaviour in a fresh slot (``grow_copy=False``: its encoders,
    composer, critic and decoder start from their initialisation, the old ones frozen, as Alg. 4.1 adds them;
    ``stride.grow_copy=true`` is the copy-initialised warm start of the cpu preset). MLP widths, activation, β,
    EMA decay and the window length n + 1 are not given in the thesis: the values here are ours (window 4
    frames, decoder and critic 512-256, encoders and composer one hidden layer of 256 / 128 / 128)."""
    values = dict(grow_copy=False, frame_size=frame_size, goal_size=goal_size, action_size=action_size, window_frames=4,
                  gru_width=256, state_hidden=(256,), state_latent=128, task_hidden=(128,), task_latent=128,
                  codeword_dim=128, codes_per_behaviour=16, max_behaviours=8, composer_hidden=(128,),
                  decoder_hidden=(512, 256), critic_hidden=(512, 256), query="union")
    values.update(overrides)
    return StrideConfig(**values)


def paper_task_env_config(**overrides: Any) -> TaskEnvConfig:
    """Table 4.1's termination reward r_min = -1 and reference-state init (AMP's practice, half of the
    resets); the remaining numbers are AMP's (App. A) or ours, as documented per field."""
    values = dict(termination_reward=-1.0, reference_init_prob=0.5, task="heading", resample_every=200)
    values.update(overrides)
    return TaskEnvConfig(**values)


def cpu() -> CurriculumConfig:
    """Run then Walk on the MJX humanoid, the three methods of the curriculum, balance criterion; minutes on 2 CPU cores."""
    return CurriculumConfig(
        behaviours=("Run", "Walk"),
        env="humanoid",
        max_updates=150,
        min_updates=10,
        success_window=5,
        # balance criterion (module docstring): style and task are reported, not required, at this scale
        survival_threshold=0.9,
        style_threshold=0.0,
        task_threshold=0.0,
        eval_envs=8,
        eval_steps=64,
        trace_steps=64,
        ppo=PPOConfig(num_envs=16, rollout_length=16, num_minibatches=4, update_epochs=2, learning_rate=3e-4,
                      gamma=0.95, gae_lambda=0.95, episode_length=64, updates_per_chunk=5, distribution="clipped_gaussian",
                      policy_hidden=(64, 64), value_hidden=(64, 64), activation="elu"),
        amp=AMPConfig(hidden=(64, 64), batch_size=128, disc_steps=4, buffer_size=4096, normalizer="running"),
        stride=StrideConfig(frame_size=FRAME_SIZE, goal_size=3, action_size=17, window_frames=2, gru_width=32,
                            state_hidden=(32,), state_latent=16, task_hidden=(32,), task_latent=16, codeword_dim=16,
                            codes_per_behaviour=16, max_behaviours=2, composer_hidden=(32,), decoder_hidden=(64,),
                            critic_hidden=(64,)),
        task_env=TaskEnvConfig(window_frames=2),
    )


def paper() -> CurriculumConfig:
    """The eight behaviours of §4.5.1 with Table 4.1 / Alg. 4.1 settings (a GPU run)."""
    return CurriculumConfig(
        behaviours=ORDER_1,
        env="humanoid",
        max_updates=2500,
        min_updates=50,
        success_window=20,
        style_from_below=True,  # with α_D = 1e-5 the untrained D's high style reward lasts hundreds of iterations
        # style 0.357 = D >= 0.3 on the agent's windows; task 0.70 = about 0.1 m/s of progress (standing earns 0.669)
        style_threshold=0.357,
        task_threshold=0.70,
        eval_envs=64,
        eval_steps=300,
        trace_steps=300,
        ppo=paper_ppo_config(episode_length=300, updates_per_chunk=25, distribution="clipped_gaussian",
                             policy_hidden=(512, 256), value_hidden=(512, 256), activation="elu"),
        amp=paper_amp_config(),
        stride=paper_stride_config(FRAME_SIZE, 3, 17),
        task_env=paper_task_env_config(),
    )


def demo() -> CurriculumConfig:
    """``make demo``'s STRIDE: two behaviours on the pure-JAX StyleToyEnv, STRIDE alone (no baselines), a few updates."""
    return CurriculumConfig(
        behaviours=("Run", "Walk"), methods=("stride",), env="toy", max_updates=12, min_updates=4,
        success_window=2, style_threshold=0.3, task_threshold=0.05, eval_envs=4, eval_steps=16, trace_steps=16,
        toy_window=2,
        ppo=PPOConfig(num_envs=16, rollout_length=8, num_minibatches=2, update_epochs=2, episode_length=16,
                      updates_per_chunk=4, policy_hidden=(32,), value_hidden=(32,)),
        amp=AMPConfig(hidden=(32,), batch_size=64, disc_steps=1, buffer_size=256),
        stride=StrideConfig(frame_size=3, goal_size=3, action_size=3, window_frames=2, gru_width=16, state_hidden=(16,),
                            state_latent=8, task_hidden=(16,), task_latent=8, codeword_dim=8, codes_per_behaviour=8,
                            max_behaviours=2, composer_hidden=(16,), decoder_hidden=(16,), critic_hidden=(16,)),
    )


PRESETS = {"cpu": cpu, "paper": paper, "demo": demo}
