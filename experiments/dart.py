"""Presets for thesis chapter 3, DART (``jaxprior dart train --preset NAME``, ``make train-dart``).

* ``paper``: the IRIS/DART schedule (Micheli et al. 2023; thesis Tables 3.6-3.8): 600 epochs of 200 collected
  steps (collection for the first 500 epochs = 100k agent steps, ε = 0.01); tokenizer / world model /
  actor-critic train 200 steps each per epoch after epochs 5 / 25 / 50 with batches of 256 frames / 64 x 20
  steps / 64 imagined trajectories (burn-in 20, horizon 20); lr 1e-4 everywhere; test with temperature 0.5 over
  100 episodes with the 108k-frame cap. Table 3.6 gives the tokenizer batch as 64; the IRIS schedule (which
  DART trains with) uses 256 frames, so 256 here. IRIS caps *training* games at 20,000 frames; so does this
  preset.
* ``cpu``: every phase end to end on 2 CPU cores in minutes: the ``tiny`` component configs (tokenizer N = 32,
  d = 16, K = 16 of the 64x64 frames; 32-d transformers), 12 epochs of 250 steps (3,000 env steps), the
  components start after epochs 1 / 2 / 4 with 40 / 40 / 20 updates per epoch, 2 test episodes capped at 2,000
  frames (a full Pong game lasts ~3-4k frames even when lost 0-21; the cap keeps the evaluation short).

* ``demo``: ``make demo``'s smallest honest size (the cpu preset cut to 5 epochs of 200 steps, one test game capped
  at 800 frames, so its score is flagged as capped): it shows that every phase runs, not that anything is learnt.

* ``minatar`` / ``minatar-tiny``: JAX-native pixel games (MinAtar through gymnax, our PixelCatch;
  ``jaxprior/envs/minatar.py``), whose epochs compile into one program (``DartAgent.run_epochs``): 100k env
  steps on MinAtar-Breakout, and the learning-test size on PixelCatch. Their deviations from Tables 3.5-3.8 are
  listed in the factories' docstrings.

``cpu`` and ``paper`` take ``--game Crafter`` (Hafner 2021's 64x64 Crafter through the same host-batched env interface):
episodes are capped at ``crafter_length`` steps (paper: Hafner's 10,000; cpu: 500), and the report adds
the Crafter score of the test episodes (Eq. 1 of Hafner 2021) to their mean return.

Every preset keeps the thesis' token-by-token imagination, ``world_model.decode=sequential`` (IRIS/DART: K + 1
GPT calls per imagined step). ``world_model.decode=parallel`` switches any preset to parallel observation
prediction (Cohen et al. 2024, REM: K learned prediction tokens give a whole frame in one pass, 2 GPT calls per
step), a deviation beyond the thesis (:mod:`jaxprior.dart.world_model`, "Decode options").

The component sizes the presets (and the tests) build on are functions here too: ``tokenizer_paper`` /
``tokenizer_tiny``, ``world_model_paper`` / ``world_model_tiny``, ``policy_paper`` / ``policy_tiny``, and the
thesis' two transformer stacks ``world_model_transformer`` (Table 3.7) and ``policy_transformer`` (Table 3.8).
"""

from jaxprior.core.transformer import TransformerConfig
from jaxprior.dart.agent import PLACEHOLDER_ACTIONS, DartConfig
from jaxprior.dart.policy import PolicyConfig
from jaxprior.dart.tokenizer import TokenizerConfig
from jaxprior.dart.world_model import WorldModelConfig

# ------------------------------------------------------------------------------------------- components


def tokenizer_paper(**overrides) -> TokenizerConfig:
    """Table 3.6 with IRIS' unprinted details (64 base channels, attention at 8 and 16): the config defaults."""
    return TokenizerConfig(**overrides)


def tokenizer_tiny(**overrides) -> TokenizerConfig:
    """CPU/test size: 8 base channels, 1 res block per level, attention at 8×8 only, N = 32, d = 16.

    Still 64×64 → 4×4 = 16 tokens, so shapes match the paper model. lr 1e-3 because the tiny model is trained
    for few steps (Table 3.6's 1e-4 is the paper value).
    """
    values = dict(base_channels=8, num_res_blocks=1, attn_resolutions=(8,), norm_groups=4, codebook_size=32,
                  embed_dim=16, learning_rate=1e-3, batch_size=16)
    values.update(overrides)
    return TokenizerConfig(**values)


def world_model_paper(num_actions: int, **overrides) -> WorldModelConfig:
    """Thesis Table 3.7 (with K = 16, N = 512 from Table 3.6): 256-d, 10 layers, 4 heads, 20 x 17 positions."""
    return WorldModelConfig(num_actions=num_actions, **overrides)


def world_model_tiny(num_actions: int, **overrides) -> WorldModelConfig:
    """A CPU-test size: K = 4 tokens of N = 16, 6 steps of context, 32-d, 2 layers, 2 heads, no dropout, lr 3e-3
    (a larger step so that a few hundred updates learn a toy process)."""
    values = dict(num_actions=num_actions, tokens_per_frame=4, vocab_size=16, context_steps=6, embed_dim=32,
                  num_layers=2, num_heads=2, embed_dropout=0.0, attention_dropout=0.0, residual_dropout=0.0,
                  horizon=4, batch_size=16, learning_rate=3e-3)
    values.update(overrides)
    return WorldModelConfig(**values)


def policy_paper(num_actions: int, **overrides) -> PolicyConfig:
    """Thesis Table 3.8 with the IRIS schedule: N = 512, K = 16, 512-d, 6 layers, 8 heads, dropout 0.2,
    γ = 0.995, λ = 0.95, η = 0.001, lr 1e-4, clip 10, H = 20, burn-in 20, batch 64, T = 1.0 / 0.5."""
    return PolicyConfig(num_actions=num_actions, **overrides)


def policy_tiny(num_actions: int, **overrides) -> PolicyConfig:
    """A CPU-sized configuration for tests and smoke runs: N = 16, K = 4, 32-d, 2 layers, 2 heads."""
    values = dict(vocab_size=16, tokens_per_obs=4, codebook_dim=32, embed_dim=32, num_layers=2, num_heads=2,
                  mlp_ratio=2, dropout=0.0, horizon=5, burn_in=2, batch_size=8, learning_rate=1e-3)
    values.update(overrides)
    return PolicyConfig(num_actions=num_actions, **values)


def world_model_transformer(**overrides) -> TransformerConfig:
    """Thesis Table 3.7: GPT world model, 256-d, 10 layers, 4 heads, all dropouts 0.1, 20 x 17 positions."""
    values = dict(embed_dim=256, num_layers=10, num_heads=4, dropout=0.1, attention_dropout=0.1,
                  embed_dropout=0.1, max_len=20 * 17)
    values.update(overrides)
    return TransformerConfig(**values)


def policy_transformer(**overrides) -> TransformerConfig:
    """Thesis Table 3.8: ViT policy encoder, 512-d, 6 layers, 8 heads, dropout 0.2, 18 input tokens.

    Table 3.8 gives one dropout value; it is used for the residual, attention and embedding dropout.
    """
    values = dict(embed_dim=512, num_layers=6, num_heads=8, dropout=0.2, attention_dropout=0.2,
                  embed_dropout=0.2, max_len=18)
    values.update(overrides)
    return TransformerConfig(**values)


# ------------------------------------------------------------------------------------------- run presets


def paper() -> DartConfig:
    """The IRIS/DART schedule of Tables 3.6-3.8: 600 epochs, 100k collected steps, 100 test episodes."""
    return DartConfig(
        game="Pong",
        tokenizer=tokenizer_paper(batch_size=256, learning_rate=1e-4),
        world_model=world_model_paper(PLACEHOLDER_ACTIONS, batch_size=64, context_steps=20, learning_rate=1e-4),
        policy=policy_paper(PLACEHOLDER_ACTIONS, batch_size=64, horizon=20, burn_in=20, learning_rate=1e-4,
                            epsilon=0.01, temperature_test=0.5),
        epochs=600, collect_steps=200, collect_epochs=500,
        tokenizer_start=5, world_model_start=25, actor_critic_start=50,
        tokenizer_steps=200, world_model_steps=200, actor_critic_steps=200,
        train_max_frames=20_000, eval_episodes=100, eval_max_frames=108_000, checkpoint_every=10,
    )


def cpu() -> DartConfig:
    """Every phase end to end on 2 CPU cores in minutes: tiny components, 12 epochs of 250 steps, 2 test games."""
    return DartConfig(
        game="Pong",
        tokenizer=tokenizer_tiny(batch_size=16),
        world_model=world_model_tiny(PLACEHOLDER_ACTIONS, batch_size=8, context_steps=6),
        policy=policy_tiny(PLACEHOLDER_ACTIONS, batch_size=8, horizon=5, burn_in=3),
        epochs=12, collect_steps=250, collect_epochs=12,
        tokenizer_start=1, world_model_start=2, actor_critic_start=4,
        tokenizer_steps=40, world_model_steps=40, actor_critic_steps=20,
        train_max_frames=20_000, eval_episodes=2, eval_max_frames=2_000, eval_chunk=250, checkpoint_every=4,
        crafter_length=500,  # GAME=Crafter: short episodes, so the CPU evaluation ends in seconds
    )


def demo() -> DartConfig:
    """``make demo``'s DART: the cpu preset cut to 5 epochs of 200 steps, every phase once, one capped test game."""
    import dataclasses

    return dataclasses.replace(cpu(), epochs=5, collect_steps=200, collect_epochs=5, tokenizer_steps=20,
                               world_model_steps=20, actor_critic_steps=10, eval_episodes=1, eval_max_frames=800,
                               eval_chunk=200, checkpoint_every=5)


# ------------------------------------------------------------------------------------------- JAX pixel games


def tokenizer_minatar(**overrides) -> TokenizerConfig:
    """The tokenizer for 10 x 10 x c MinAtar frames: one 2x down-sampling (5 x 5 grid, K = 25 tokens of a
    2 x 2 x c patch each), 32 / 64 channels, one res block per level, no attention, N = 64, d = 32, lr 1e-3.

    Deviations from Table 3.6 (64x64 RGB, 4 down-samplings to K = 16, N = 512, d = 512, attention at 8 / 16,
    lr 1e-4): sized for 10 x 10 binary frames (whose object channels replace RGB; image_size and channels are
    copied from the game by ``DartConfig.resolved``); no perceptual loss (``perceptual_weight=0``: its feature
    net reads RGB texture, and the frames are binary object masks); L2 reconstruction (the binary pixels'
    reconstruction is then a per-pixel regression to {-1, 1}); the larger step because CPU runs give it few
    updates."""
    values = dict(image_size=10, channels=4, base_channels=32, channel_mult=(1, 2), num_down=1, num_res_blocks=1,
                  attn_resolutions=(), norm_groups=8, codebook_size=64, embed_dim=32, perceptual_weight=0.0,
                  reconstruction="l2", learning_rate=1e-3, batch_size=64)
    values.update(overrides)
    return TokenizerConfig(**values)


def minatar() -> DartConfig:
    """MinAtar (10x10xc frames, JAX-native, the whole loop compiled): 100 epochs x 1,000 steps = 100k env steps.

    Components (parameter counts on MinAtar-Breakout, 3 actions, from ``tests/test_minatar.py``): tokenizer
    :func:`tokenizer_minatar` (K = 25, N = 64, d = 32; 690,884 parameters with the codebook); GPT world model
    128-d, 3 layers, 4 heads, 8 steps of context (8 x 26 = 208 positions), dropout 0.1, lr 3e-4 (691,909);
    policy 128-d, 2 layers, 4 heads, dropout 0.1, H = 10, burn-in 4, batch 32, lr 3e-4, γ = 0.99 (409,092). Schedule: 4 emulators, 250
    steps each per epoch (1,000 env steps), the components start after epochs 1 / 2 / 5 with 100 / 100 / 50
    updates per epoch; ``world_model.decode=parallel``; test: 16 episodes at temperature 0.5 (time limit the
    game's own, 1,000 steps; Freeway 2,500).

    Deviations from Tables 3.5-3.8 and the IRIS schedule, all for the frame size and a CPU-sized budget:
    Table 3.6 tokenizer (see :func:`tokenizer_minatar`); Table 3.7 GPT 256-d / 10 layers / 4 heads / 20 steps ->
    128-d / 3 / 4 / 8 steps, lr 1e-4 -> 3e-4, batch 64 -> 32; Table 3.8 policy 512-d / 6 layers / 8 heads /
    dropout 0.2 -> 128-d / 2 / 4 / 0.1, H = 20 -> 10, burn-in 20 -> 4, batch 64 -> 32, lr 1e-4 -> 3e-4,
    γ = 0.995 -> 0.99 (MinAtar episodes are short; IRIS' Atari γ over 4-frame steps); Table 3.5's IRIS
    schedule (1 env, 200 steps / epoch, 200 updates of each component per epoch, starts 5 / 25 / 50) ->
    4 envs x 250 steps, 100 / 100 / 50 updates, starts 1 / 2 / 5 (the ratio of updates to env steps is 1/10 of
    IRIS' and the world model trains with 1/2 of its batch); parallel observation prediction (Cohen et al.
    2024) instead of the thesis' token-by-token imagination (``world_model.decode=sequential`` restores it;
    25 tokens a frame make it 26 GPT calls per imagined step). No sticky-action change: MinAtar's 0.1."""
    return DartConfig(
        game="MinAtar-Breakout",
        num_envs=4,
        tokenizer=tokenizer_minatar(),
        world_model=world_model_paper(PLACEHOLDER_ACTIONS, context_steps=8, embed_dim=128, num_layers=3, num_heads=4,
                                      batch_size=32, learning_rate=3e-4, horizon=10, decode="parallel"),
        policy=policy_paper(PLACEHOLDER_ACTIONS, embed_dim=128, num_layers=2, num_heads=4, dropout=0.1, horizon=10,
                            burn_in=4, batch_size=32, learning_rate=3e-4, gamma=0.99),
        epochs=100, collect_steps=250, collect_epochs=100,
        tokenizer_start=1, world_model_start=2, actor_critic_start=5,
        tokenizer_steps=100, world_model_steps=100, actor_critic_steps=50,
        eval_episodes=16, eval_max_frames=2_500, eval_chunk=500, checkpoint_every=10,
    )


def minatar_tiny() -> DartConfig:
    """The learning test's size (``tests/test_dart_learning.py``): PixelCatch (8x8x2, ours; K = 16 tokens), the
    minatar tokenizer at N = 32 / 16 channels, a 32-d 2-layer GPT and policy, 16 epochs x 64 env steps with the
    components from epochs 1 / 2 / 4 (20 / 30 / 15 updates per epoch), parallel decode, 64 test episodes; the
    same deviations as :func:`minatar`, smaller still, and γ = 0.9 for the 7-step catch episodes."""
    return DartConfig(
        game="PixelCatch",
        num_envs=8,
        tokenizer=tokenizer_minatar(base_channels=16, codebook_size=32, embed_dim=16, norm_groups=4, batch_size=32,
                                    learning_rate=2e-3),
        world_model=world_model_tiny(PLACEHOLDER_ACTIONS, context_steps=4, batch_size=16, decode="parallel"),
        policy=policy_tiny(PLACEHOLDER_ACTIONS, batch_size=32, horizon=7, burn_in=1, gamma=0.9, epsilon=0.0),
        epochs=16, collect_steps=8, collect_epochs=16,
        tokenizer_start=1, world_model_start=2, actor_critic_start=4,
        tokenizer_steps=20, world_model_steps=30, actor_critic_steps=15,
        eval_episodes=64, eval_max_frames=8, eval_chunk=8, checkpoint_every=8, tensorboard=False,
    )


PRESETS = {"cpu": cpu, "paper": paper, "demo": demo, "minatar": minatar, "minatar-tiny": minatar_tiny}
