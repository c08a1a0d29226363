"""Presets for thesis chapter 3, DART (``jaxprior dart train --preset NAME``, ``make train-dart``).

* ``paper``: the IRIS/DART schedule (DESIGN.md; thesis Tables 3.6-3.8): 600 epochs of 200 collected steps
  (collection for the first 500 epochs = 100k agent steps, ε = 0.01); tokenizer / world model / actor-critic train
  200 steps each per epoch after epochs 5 / 25 / 50 with batches of 256 frames / 64 x 20 steps / 64 imagined
  trajectories (burn-in 20, horizon 20); lr 1e-4 everywhere; test with temperature 0.5 over 100 episodes with the
  108k-frame cap. Table 3.6 gives the tokenizer batch as 64; the IRIS schedule of DESIGN.md (which DART trains
  with) uses 256 frames, so 256 here. IRIS caps *training* games at 20,000 frames; so does this preset.
* ``cpu``: every phase end to end on 2 CPU cores in minutes: the ``tiny`` component configs (tokenizer N = 32,
  d = 16, K = 16 of the 64x64 frames; 32-d transformers), 12 epochs of 250 steps (3,000 env steps), the
  components start after epochs 1 / 2 / 4 with 40 / 40 / 20 updates per epoch, 2 test episodes capped at 2,000
  frames (a full Pong game lasts ~3-4k frames even when lost 0-21; the cap keeps the evaluation short).

Both take ``--game Crafter`` (Hafner 2021's 64x64 Crafter through the same host-batched env interface):
episodes are capped at ``crafter_length`` steps (paper: Hafner's 10,000; cpu: 500), and the report adds
the Crafter score of the test episodes (Eq. 1 of Hafner 2021) to their mean return.
"""

from jaxprior.dart.agent import PLACEHOLDER_ACTIONS, DartConfig
from jaxprior.dart.policy import PolicyConfig
from jaxprior.dart.tokenizer import TokenizerConfig
from jaxprior.dart.world_model import WorldModelConfig


def paper() -> DartConfig:
    return DartConfig(
        game="Pong",
        tokenizer=TokenizerConfig.paper(batch_size=256, learning_rate=1e-4),
        world_model=WorldModelConfig.paper(PLACEHOLDER_ACTIONS, batch_size=64, context_steps=20, learning_rate=1e-4),
        policy=PolicyConfig.paper(PLACEHOLDER_ACTIONS, batch_size=64, horizon=20, burn_in=20, learning_rate=1e-4,
                                  epsilon=0.01, temperature_test=0.5),
        epochs=600, collect_steps=200, collect_epochs=500,
        tokenizer_start=5, world_model_start=25, actor_critic_start=50,
        tokenizer_steps=200, world_model_steps=200, actor_critic_steps=200,
        train_max_frames=20_000, eval_episodes=100, eval_max_frames=108_000, checkpoint_every=10,
    )


def cpu() -> DartConfig:
    return DartConfig(
        game="Pong",
        tokenizer=TokenizerConfig.tiny(batch_size=16),
        world_model=WorldModelConfig.tiny(PLACEHOLDER_ACTIONS, batch_size=8, context_steps=6),
        policy=PolicyConfig.tiny(PLACEHOLDER_ACTIONS, batch_size=8, horizon=5, burn_in=3),
        epochs=12, collect_steps=250, collect_epochs=12,
        tokenizer_start=1, world_model_start=2, actor_critic_start=4,
        tokenizer_steps=40, world_model_steps=40, actor_critic_steps=20,
        train_max_frames=20_000, eval_episodes=2, eval_max_frames=2_000, eval_chunk=250, checkpoint_every=4,
        crafter_length=500,  # GAME=Crafter: short episodes, so the CPU evaluation ends in seconds
    )


PRESETS = {"cpu": cpu, "paper": paper}
