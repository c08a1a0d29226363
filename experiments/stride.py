"""Presets for thesis chapter 4 (``jaxprior stride train --preset NAME``, ``make train-stride``).

* ``cpu``: two short behaviours (Run, then Walk) of the Order-1 curriculum on the Brax MJX humanoid, all
  three methods, in minutes on 2 CPU cores: 16 worlds, 64-step episodes, tiny networks, a cap of 20 PPO
  iterations per behaviour. It checks the machinery (growth, frozen slice, forgetting, analyses), not the
  figures: at this budget a behaviour that misses the thresholds is reported at the cap, censored.
* ``paper``: the eight behaviours of §4.5.1 with Table 4.1 (H = 8, N_env = 512, B = 256, E = 5, lr 1e-4,
  α_D = 1e-5, γ = λ = 0.95, 2500 epochs, d_c = 128, r_min = -1) and Alg. 4.1 sizes (StrideConfig.paper),
  for a GPU. ``--order 2`` (experiment.main) switches to curriculum.ORDER_2.
"""

from jaxprior.core.ppo import PPOConfig
from jaxprior.stride.amp import AMPConfig
from jaxprior.stride.curriculum import ORDER_1, CurriculumConfig
from jaxprior.stride.policy import StrideConfig, paper_ppo_config
from jaxprior.stride.task_env import FRAME_SIZE, TaskEnvConfig


def cpu() -> CurriculumConfig:
    return CurriculumConfig(
        behaviours=("Run", "Walk"),
        env="humanoid",
        max_updates=20,
        min_updates=5,
        success_window=3,
        # above log 2 = 0.69, the style reward an untrained (D = 0.5) discriminator pays, so reaching it
        # means the policy fools a discriminator that has learned something
        style_threshold=0.75,
        task_threshold=0.3,
        eval_envs=8,
        eval_steps=64,
        trace_steps=64,
        ppo=PPOConfig(num_envs=16, rollout_length=16, num_minibatches=4, update_epochs=2, learning_rate=3e-4,
                      gamma=0.95, gae_lambda=0.95, episode_length=64, updates_per_chunk=5, distribution="clipped_gaussian",
                      policy_hidden=(64, 64), value_hidden=(64, 64), activation="elu"),
        amp=AMPConfig(hidden=(64, 64), batch_size=128, disc_steps=4, buffer_size=4096),
        stride=StrideConfig(frame_size=FRAME_SIZE, goal_size=3, action_size=17, window_frames=2, gru_width=32,
                            state_hidden=(32,), state_latent=16, task_hidden=(32,), task_latent=16, codeword_dim=16,
                            codes_per_behaviour=16, max_behaviours=2, composer_hidden=(32,), decoder_hidden=(64,),
                            critic_hidden=(64,)),
        task_env=TaskEnvConfig(window_frames=2),
    )


def paper() -> CurriculumConfig:
    return CurriculumConfig(
        behaviours=ORDER_1,
        env="humanoid",
        max_updates=2500,
        min_updates=50,
        success_window=20,
        eval_envs=64,
        eval_steps=300,
        trace_steps=300,
        ppo=paper_ppo_config(episode_length=300, updates_per_chunk=25, distribution="clipped_gaussian",
                             policy_hidden=(512, 256), value_hidden=(512, 256), activation="elu"),
        amp=AMPConfig.paper(),
        stride=StrideConfig.paper(FRAME_SIZE, 3, 17),
        task_env=TaskEnvConfig.paper(),
    )


PRESETS = {"cpu": cpu, "paper": paper}
