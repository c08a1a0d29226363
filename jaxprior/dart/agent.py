"""The DART agent: configuration, the three compiled training steps, collection and evaluation (thesis ch. 3).

DART (thesis §3.3, Fig. 3.1) learns in three parts that train in turn every epoch, on the IRIS schedule
(Micheli et al. 2023, the Atari 100k protocol of Kaiser et al. 2020):

1. **collect** real experience with the current policy (tokenize the frame with the VQ-VAE, one policy step with
   the MEM token carried along, ε-greedy) into the replay (:mod:`jaxprior.dart.replay`);
2. **tokenizer**: VQ-VAE steps on random replayed frames (§3.3.1, :mod:`jaxprior.dart.tokenizer`);
3. **world model**: GPT steps on replayed segments of ``context_steps`` steps, tokenized by the current tokenizer
   (§3.3.2, :mod:`jaxprior.dart.world_model`);
4. **actor-critic**: burn the policy memory in over ``burn_in`` real frames, imagine ``horizon`` steps with the
   world model from the next real frame, one update of Eq. 3.2-3.3's policy (§3.3.3, :mod:`jaxprior.dart.policy`).

Each of the three training steps is ONE jitted function (sampling from the replay, tokenizing, the update);
collection and evaluation are each one compiled ``lax.scan`` over host-side emulators.

Choices and deviations, each named:

* **One source of truth for K, N and the action count.** :meth:`DartConfig.resolved` copies the tokenizer's
  ``tokens_per_frame`` (K) and ``codebook_size`` (N) into the world-model and policy configs, the tokenizer's
  ``embed_dim`` into ``policy.codebook_dim``, and the game's minimal action count into both; values given for
  these derived keys are overwritten (they cannot disagree).
* **Collection does not call** :meth:`AtariEnv.collect`: its ``policy_fn(params, obs, key)`` has no carry, and
  DART's policy carries the MEM token from step to step (Eq. 3.2). :meth:`DartAgent.collect` is the same
  compiled ``lax.scan`` over :meth:`AtariEnv.step` with the carry ``(env state, MEM, key)`` added; MEM restarts
  from zeros after every episode end (terminated or truncated), as in the burn-in masking of the replay.
* **Imagination context** (IRIS ``ActorCritic.imagine``): the world model is restarted from the last real frame
  alone (C = 1), and the policy's memory comes from a burn-in over the ``burn_in`` real frames before it.
* **Tokens come from the current tokenizer** (IRIS re-encodes the sampled frames at every world-model /
  actor-critic step; the replay stores frames, never stale tokens). No gradient flows into the tokenizer from
  them. With the token cache (``token_cache``) :meth:`DartAgent.train_epoch` encodes the stored frames once per
  epoch, after the tokenizer's steps, and the world-model and actor-critic steps read their tokens from that
  cache: within an epoch the phases run in turn (tokenizer, then world model, then actor-critic), so the
  tokenizer does not change while the cache is read and the tokens are those IRIS computes, up to float
  rounding between batch shapes. It saves most of the encoder work: a paper-size epoch otherwise encodes
  400 x ~1,300 frames (the 64 x 20 world-model segments and the 64 x 21 actor-critic contexts), against at most
  the 100k stored frames once. ``token_cache='auto'`` (default) uses it in each epoch where it encodes fewer
  frames than the steps would (always at the paper sizes; in the small cpu preset the two are close);
  ``'never'`` keeps IRIS' on-the-fly encoding.
* **ε** lives in ``PolicyConfig.epsilon`` (Table 3.8); it applies to real collection only, and ``epsilon=0`` is
  Table 3.2's "no ε exploration". Collection runs for the first ``collect_epochs`` epochs (IRIS: 500 x 200 =
  100k steps).
* **Evaluation** (test mode of the Atari 100k protocol): no life-loss termination, temperature
  ``policy.temperature_test`` (0.5), ε = 0, ``eval_episodes`` episodes each on its own emulator (the first
  episode of every env counts, so short episodes are not over-represented); the frame cap ``eval_max_frames``
  is 108k in the paper preset and lower in the CPU preset (documented there).
* **Compile options.** ``xla_fast_compile=True`` compiles every agent function at XLA's CPU backend optimisation
  level 0 (about half the compile time, slower steps); the tests use it, the presets do not. Results are
  deterministic either way, but not bit-identical between the two settings.
* **Data parallelism** (``num_devices``, :mod:`jaxprior.core.parallel`): the replay and every parameter and
  optimiser state are replicated over the devices of one host; inside each compiled training step the
  sampled batch (tokenizer frames, world-model segments, actor-critic contexts and with them the imagined
  trajectories) is split over the devices with ``with_sharding_constraint``, so each device computes its
  share and XLA all-reduces the gradient of the global mean loss. Collection and evaluation step host
  emulators through one ordered callback and run on the mesh's first device, as without a mesh; so does the
  emulator carry. ``num_devices=1`` builds no mesh and compiles exactly the single-device programs.
* **Replay updates** copy the replay buffer once per epoch (no buffer donation, so a caller may keep an old
  :class:`TrainState`); at the paper size (100k frames, 1.2 GB) that is one device copy per epoch.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, ClassVar, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxprior.core import config as cfglib
from jaxprior.core import parallel
from jaxprior.core.config import field
from jaxprior.dart import replay as rb
from jaxprior.dart import world_model as wm
from jaxprior.dart import imagination
from jaxprior.dart.policy import DartPolicy, ImaginedRollout, PolicyConfig
from jaxprior.dart.tokenizer import Tokenizer, TokenizerConfig
from jaxprior.envs.atari import AtariConfig, AtariEnv, AtariState
from jaxprior.envs import minatar
from jaxprior.envs.crafter import CrafterConfig, CrafterEnv
from jaxprior.eval.atari_scores import GAMES as ATARI_100K_GAMES
from jaxprior.eval.crafter_score import ACHIEVEMENTS, crafter_score

#: JAX-native pixel games (:mod:`jaxprior.envs.minatar`): stepped inside the compiled programs, no host callback.
JAX_GAMES: tuple[str, ...] = tuple(minatar.GAMES)

#: Games :class:`DartConfig` accepts: the 26 Atari 100k games and Crafter (Hafner 2021; thesis §3.4), and the
#: JAX-native MinAtar games (Young & Tian 2019) and our PixelCatch (:data:`JAX_GAMES`).
GAMES: tuple[str, ...] = tuple(ATARI_100K_GAMES) + ("Crafter",) + JAX_GAMES


def frame_shape(game: str) -> tuple[int, int, int]:
    """The (H, W, C) uint8 frame the replay stores and the tokenizer reads for ``game``."""
    if game in JAX_GAMES:
        return tuple(minatar.make(game).frame_shape)
    return (64, 64, 3)

__all__ = ["DartConfig", "DartAgent", "TrainState", "CollectCarry", "PLACEHOLDER_ACTIONS"]

#: num_actions written into the nested configs before the game is known (the full ALE set); replaced by
#: :meth:`DartConfig.resolved`.
PLACEHOLDER_ACTIONS = 18


@dataclasses.dataclass(frozen=True)
class DartConfig:
    """A DART run (thesis ch. 3; defaults: the IRIS/DART schedule, Micheli et al. 2023, with
    Tables 3.6-3.8).

    Batch sizes, horizon and burn-in live in the component configs: ``tokenizer.batch_size`` (frames),
    ``world_model.batch_size`` x ``world_model.context_steps`` (segments), ``policy.batch_size``,
    ``policy.horizon`` and ``policy.burn_in``; the Table 3.2 ablations are ``policy.positional_encoding``,
    ``policy.epsilon``, ``policy.memory`` and ``policy.obs_mask_ratio``.
    """

    game: str = field("Pong", doc="Atari 100k game (ALE name), Crafter (host-batched crafter 1.8.3, 17 actions), "
                      "or a JAX-native pixel game: MinAtar-Breakout/-Asterix/-Freeway/-SpaceInvaders (gymnax 1.1.0, "
                      "10x10xc frames) or PixelCatch (ours); see jaxprior/envs/minatar.py.", choices=GAMES)
    crafter_area: int = field(64, doc="Crafter only: side of the world in cells (Hafner: 64; smaller for tests).",
                              low=16, high=256)
    crafter_length: int = field(10_000, doc="Crafter only: step limit of an episode, training and test (Hafner: "
                                            "10,000).", low=1)
    num_envs: int = field(1, doc="Emulators collecting in parallel (IRIS: 1).", low=1)
    tokenizer: TokenizerConfig = field(factory=TokenizerConfig, doc="VQ-VAE tokenizer (Table 3.6).")
    world_model: wm.WorldModelConfig = field(
        factory=lambda: wm.WorldModelConfig(num_actions=PLACEHOLDER_ACTIONS),
        doc="World model (Table 3.7); num_actions/tokens_per_frame/vocab_size are derived (resolved()).")
    policy: PolicyConfig = field(
        factory=lambda: PolicyConfig(num_actions=PLACEHOLDER_ACTIONS),
        doc="Policy and actor-critic (Table 3.8); num_actions/vocab_size/tokens_per_obs/codebook_dim are derived.")
    epochs: int = field(600, doc="Training epochs (IRIS: 600).", low=1)
    collect_steps: int = field(200, doc="Agent steps collected per env and epoch (IRIS: 200).", low=1)
    collect_epochs: int = field(500, doc="Epochs that collect (IRIS: 500, i.e. 100k steps with 200/epoch).", low=0)
    replay_capacity: int = field(0, doc="Steps kept per env; 0 = everything collected (collect_epochs x "
                                        "collect_steps).", low=0)
    tokenizer_start: int = field(5, doc="The tokenizer trains in epochs > this (IRIS: 5).", low=0)
    world_model_start: int = field(25, doc="The world model trains in epochs > this (IRIS: 25).", low=0)
    actor_critic_start: int = field(50, doc="The actor-critic trains in epochs > this (IRIS: 50).", low=0)
    tokenizer_steps: int = field(200, doc="Tokenizer updates per epoch (IRIS: 200).", low=0)
    world_model_steps: int = field(200, doc="World-model updates per epoch (IRIS: 200).", low=0)
    actor_critic_steps: int = field(200, doc="Actor-critic updates per epoch (IRIS: 200).", low=0)
    imagine_temperature: float = field(1.0, doc="Sampling temperature of the world model's observation tokens.",
                                       low=0.0)
    train_max_frames: int = field(108_000, doc="Frame cap of a training game (IRIS trains with 20,000).", low=1)
    noop_max: int = field(30, doc="No-op starts 1..noop_max after a game reset (train and test).", low=0)
    eval_episodes: int = field(100, doc="Test episodes of the final evaluation (protocol: 100).", low=1, inert=True)
    eval_max_frames: int = field(108_000, doc="Frame cap of a test episode (protocol: 108,000).", low=1)
    eval_chunk: int = field(500, doc="Agent steps per compiled evaluation scan (host checks between chunks).",
                            low=1)
    eval_every: int = field(0, doc="Also evaluate every this many epochs (0: only at the end).", low=0, inert=True)
    checkpoint_every: int = field(10, doc="Save a checkpoint every this many epochs (and after the last).", low=1,
                                  inert=True)
    max_to_keep: int = field(2, doc="Checkpoints kept on disk.", low=1, inert=True)
    tensorboard: bool = field(True, doc="Also write TensorBoard events under run_dir/tb.", inert=True)
    xla_fast_compile: bool = field(False, doc="On CPU, compile the agent's functions at XLA backend optimisation "
                                              "level 0: ~2x faster compiles, slower steps (tests, smoke runs).",
                                   inert=True)
    token_cache: Literal["auto", "always", "never"] = field(
        "auto", doc="Encode the stored frames once per epoch after the tokenizer's steps and feed the world-model "
        "and actor-critic steps from that cache (module docstring): 'auto' in each epoch where that encodes "
        "fewer frames than the steps would, 'always', or 'never' (re-encode the sampled frames at every step, "
        "as IRIS does).", inert=True)
    encode_batch: int = field(1024, doc="Frames encoded per compiled call when filling the token cache (split "
                                        "over the emulator streams).", low=1, inert=True)
    seed: int = field(0, doc="Seed of parameters, sampling, collection and evaluation.", low=0)
    num_devices: int = field(1, doc="Devices the tokenizer / world-model / actor-critic batches (and the imagination "
                             "batch) are split over, parameters replicated (0 = all visible devices of this host, "
                             "1 = one device; docs/multi_device.md); the three batch sizes must be multiples of it. "
                             "Collection and evaluation stay on the first device.", low=0, inert=True)

    #: The run's length, which a resume may raise (a finished run continues to the new count), and its checkpoint
    #: counter.
    RESUME_BUDGET: ClassVar[dict] = {"epochs": "epoch"}

    def __post_init__(self):
        cfglib.validate(self)
        if self.game in JAX_GAMES:  # the frame side / channels are copied from the game in resolved()
            h = frame_shape(self.game)[0]
            if h % (2 ** self.tokenizer.num_down):
                raise cfglib.ConfigError(f"DartConfig: {self.game}'s {h}x{h} frames need a tokenizer.num_down with "
                                         f"2^num_down dividing {h}, got num_down={self.tokenizer.num_down}")
            if self.tokenizer.perceptual_weight > 0:
                raise cfglib.ConfigError(f"DartConfig: {self.game}'s frames are binary object channels, not RGB; "
                                         f"expected tokenizer.perceptual_weight=0, got {self.tokenizer.perceptual_weight}")
        elif self.tokenizer.image_size != 64 or self.tokenizer.channels != 3:
            raise cfglib.ConfigError(
                f"DartConfig: the tokenizer must read the 64x64 RGB Atari frames, got image_size="
                f"{self.tokenizer.image_size}, channels={self.tokenizer.channels}")

    def resolved(self, num_actions: int) -> "DartConfig":
        """This config with K, N, d and the action count copied into the world-model and policy configs."""
        t = self.tokenizer
        if self.game in JAX_GAMES:  # the game's frame (H, W, C) is the tokenizer's input
            h, _, c = frame_shape(self.game)
            t = dataclasses.replace(t, image_size=h, channels=c)
        w = dataclasses.replace(self.world_model, num_actions=num_actions, tokens_per_frame=t.tokens_per_frame,
                                vocab_size=t.codebook_size)
        p = dataclasses.replace(self.policy, num_actions=num_actions, vocab_size=t.codebook_size,
                                tokens_per_obs=t.tokens_per_frame, codebook_dim=t.embed_dim)
        out = dataclasses.replace(self, tokenizer=t, world_model=w, policy=p)
        if out.world_model.context_steps < 2:
            raise cfglib.ConfigError(f"DartConfig: world_model.context_steps must be >= 2 (a context frame and an "
                                     f"imagined step), got {out.world_model.context_steps}")
        return out

    def episode_length(self, *, test: bool = False) -> int:
        """JAX games: the step limit of a training (or test) episode, a truncation: the game's own limit
        (:func:`jaxprior.envs.minatar.episode_length`), capped by ``eval_max_frames`` in test mode."""
        n = minatar.episode_length(self.game)
        return min(n, self.eval_max_frames) if test else n

    @property
    def jax_native(self) -> bool:
        """Whether the game is stepped inside the compiled programs (:data:`JAX_GAMES`)."""
        return self.game in JAX_GAMES

    @property
    def capacity(self) -> int:
        return self.replay_capacity or max(self.collect_epochs * self.collect_steps, self.collect_steps)

    def atari(self, *, test: bool = False, num_envs: int | None = None, seed: int | None = None) -> AtariConfig:
        """The Atari 100k env config of this run (training, or test mode)."""
        c = AtariConfig(game=self.game, num_envs=num_envs or self.num_envs, noop_max=self.noop_max,
                        max_frames=self.train_max_frames, seed=self.seed if seed is None else seed)
        return c.test_mode(self.eval_max_frames) if test else c

    def make_env(self, *, test: bool = False, num_envs: int | None = None, seed: int | None = None):
        """The run's env: an :class:`AtariEnv` (training or test mode), or for ``game="Crafter"`` a
        :class:`CrafterEnv` (no life loss, no-ops or frame skip: train and test differ only in the seed)."""
        if self.game in JAX_GAMES:
            from jaxprior.dart.jax_env import JaxPixelBatch

            return JaxPixelBatch(minatar.make(self.game), num_envs or self.num_envs, self.episode_length(test=test),
                                 seed=self.seed if seed is None else seed)
        if self.game == "Crafter":
            return CrafterEnv(CrafterConfig(num_envs=num_envs or self.num_envs, area=self.crafter_area,
                                            length=self.crafter_length, seed=self.seed if seed is None else seed))
        return AtariEnv(self.atari(test=test, num_envs=num_envs, seed=seed))


@struct.dataclass
class TrainState:
    """The whole state of a DART run between two epochs (what a checkpoint holds, with the host snapshot)."""

    tokenizer: Any
    world_model: Any
    policy: Any
    replay: rb.ReplayState
    env: Any  # AtariState / CrafterEnv's state (host emulators) or JaxBatchState (JAX games)
    mem: jax.Array
    key: jax.Array
    epoch: jax.Array
    env_steps: jax.Array


@struct.dataclass
class CollectCarry:
    env: Any
    mem: jax.Array
    key: jax.Array


class DartAgent:
    """The compiled functions of one resolved :class:`DartConfig` and its emulators.

    Build once per config: every method compiles on first use and is reused (also across runs in one process,
    e.g. an interrupted and a resumed run; the emulator batch is then reset or restored in place).
    """

    def __init__(self, config: DartConfig):
        if not isinstance(config, DartConfig):
            raise TypeError(f"DartAgent: expected a DartConfig, got {type(config).__name__}")
        self.mesh = parallel.mesh_for(config.num_devices)  # a device count it refuses: before the emulators start
        self.env = config.make_env()
        cfg = config.resolved(self.env.action_size)
        self.config = cfg
        self.num_actions = self.env.action_size
        self.tokenizer = Tokenizer(cfg.tokenizer)
        self.policy = DartPolicy(cfg.policy)
        self._eval_env = None
        self.last_eval_achievements = None  # (eval_episodes, 22) after evaluate() on Crafter
        fast = cfg.xla_fast_compile and jax.default_backend() == "cpu"
        options = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True} if fast else None
        self.jit = functools.partial(jax.jit, compiler_options=options)
        if self.mesh is None:
            on_mesh = on_host = self.jit
        else:
            if jax.process_count() > 1:
                raise cfglib.ConfigError(
                    f"num_devices = {cfg.num_devices}: DART steps its emulators from one process (host callbacks); "
                    f"expected a single-host run, got {jax.process_count()} processes")
            for key, value in (("tokenizer.batch_size", cfg.tokenizer.batch_size),
                               ("world_model.batch_size", cfg.world_model.batch_size),
                               ("policy.batch_size", cfg.policy.batch_size)):
                parallel.check_batch(self.mesh, key, value)
            self._replicated = parallel.replicated(self.mesh)
            self._host_device = jax.sharding.SingleDeviceSharding(self.mesh.devices.flat[0])
            # Training steps: every input and output replicated over the mesh (batches split inside);
            # collection / evaluation (host emulators): pinned to the mesh's first device.
            on_mesh = functools.partial(self.jit, in_shardings=self._replicated, out_shardings=self._replicated)
            on_host = functools.partial(self.jit, in_shardings=self._host_device, out_shardings=self._host_device)
        self._on_host = on_host
        self.tokenizer_step = on_mesh(self._tokenizer_step)
        self.world_model_step = on_mesh(self._world_model_step)
        self.actor_critic_step = on_mesh(self._actor_critic_step)
        self.world_model_step_cached = on_mesh(self._world_model_step_cached)
        self.actor_critic_step_cached = on_mesh(self._actor_critic_step_cached)
        self._encode_chunk = on_mesh(self._encode_chunk_impl, donate_argnums=(2,))
        self.collect = on_host(self._collect)
        self._eval_chunk = on_host(self._eval_scan)
        self._env_reset = on_host(self.env.reset)
        self._build_jit = on_mesh(self._build)
        self._add = on_mesh(self._add_impl)
        self._eval_reset = None
        self._attention_map = None  # jitted, built by attention_map on first use
        # JAX games: whole epochs (collection + the three training phases + imagination) as one program
        self._run_epochs = on_mesh(self._epochs_impl, static_argnums=(1,)) if cfg.jax_native else None

    @property
    def eval_env(self) -> AtariEnv:
        """The test-mode emulators (``eval_episodes`` of them), built on first use."""
        if self._eval_env is None:
            cfg = self.config
            self._eval_env = cfg.make_env(test=True, num_envs=cfg.eval_episodes, seed=cfg.seed + 1)
            self._eval_reset = self._on_host(self._eval_env.reset)
        return self._eval_env

    # ------------------------------------------------------------------ state

    def _build(self, key):
        cfg = self.config
        k_tok, k_wm, k_pol = jax.random.split(key, 3)
        tok = self.tokenizer.init_train(k_tok)
        codebook = tok.codebook.codes if cfg.policy.token_embedding == "codebook" else None
        return (tok, wm.create_train_state(k_wm, cfg.world_model), self.policy.init_train_state(k_pol, codebook),
                rb.init(cfg.num_envs, cfg.capacity, frame_shape(cfg.game)))

    def init(self, key: jax.Array) -> TrainState:
        """Fresh parameters, an empty replay and freshly reset emulators (seeded from ``key``)."""
        k_params, k_env, key = jax.random.split(key, 3)
        tok, wms, pol, rep = self._build_jit(k_params)  # one compile instead of op-by-op initialisation
        return self.place(TrainState(tokenizer=tok, world_model=wms, policy=pol, replay=rep, env=self._env_reset(k_env),
                                     mem=self.policy.initial_memory(self.config.num_envs), key=key,
                                     epoch=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.int32)))

    def place(self, state: TrainState) -> TrainState:
        """``state`` in the layout of this agent's mesh: models, optimisers, replay, key and counters
        replicated, the emulator carry (``env``, ``mem``) on the collection device; unchanged without a mesh
        (e.g. a restored checkpoint, whose arrays come back on one device)."""
        if self.mesh is None:
            return state
        if self.config.jax_native:  # no host emulators: the worlds are replicated like the rest
            return jax.device_put(state, self._replicated)
        host = {"env": state.env, "mem": state.mem}
        rest = state.replace(env=None, mem=None)
        rest = jax.device_put(rest, self._replicated)
        host = jax.device_put(host, self._host_device)
        return rest.replace(env=host["env"], mem=host["mem"])

    def abstract_state(self) -> TrainState:
        """Shapes/dtypes of :meth:`init`'s state without resetting the emulators (a restore target)."""
        tok, wms, pol, rep = jax.eval_shape(self._build, jax.random.PRNGKey(0))
        if self.config.jax_native:
            env = self.env.abstract_state()
        else:
            env = AtariState(**jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype), self.env.result_shapes))
        return TrainState(tokenizer=tok, world_model=wms, policy=pol, replay=rep, env=env,
                          mem=jax.ShapeDtypeStruct((self.config.num_envs, self.config.policy.embed_dim), jnp.float32),
                          key=jax.ShapeDtypeStruct((2,), jnp.uint32), epoch=jax.ShapeDtypeStruct((), jnp.int32),
                          env_steps=jax.ShapeDtypeStruct((), jnp.int32))

    # ------------------------------------------------------------------ acting

    def tokens(self, tok_state, frames):
        """Tokens (..., K) of uint8 frames (..., 64, 64, 3) under the current tokenizer (no gradient; traceable,
        for use inside the agent's compiled functions or a caller's jit)."""
        x = frames.astype(jnp.float32) / 255.0
        return jax.lax.stop_gradient(self.tokenizer.encode_inline(tok_state.params, tok_state.codebook, x))

    def _act(self, tok_state, pol_params, mem, obs, key, temperature, epsilon):
        tokens = self.tokens(tok_state, obs)
        fn = self.policy.policy_fn(pol_params, temperature, train=False, epsilon=epsilon)
        action, new_mem, _ = fn(mem, tokens, key)
        return action, new_mem

    def _collect(self, tok_state, pol_params, carry: CollectCarry):
        cfg = self.config
        zero = self.policy.initial_memory(cfg.num_envs)

        def body(c: CollectCarry, _):
            key, k_act = jax.random.split(c.key)
            action, mem = self._act(tok_state, pol_params, c.mem, c.env.obs, k_act, cfg.policy.temperature_train,
                                    cfg.policy.epsilon)
            nxt = self.env.step(c.env, action)
            end = nxt.terminated | nxt.truncated
            mem = jnp.where(end[:, None], zero, mem)
            rec = dict(obs=c.env.obs, action=action, reward=nxt.reward, terminated=nxt.terminated,
                       truncated=nxt.truncated, episode_return=nxt.info["episode_return"])
            return CollectCarry(env=nxt, mem=mem, key=key), rec

        return jax.lax.scan(body, carry, None, length=cfg.collect_steps)

    def collect_epoch(self, state: TrainState) -> tuple[TrainState, dict]:
        """Collect ``collect_steps`` steps per env with the current policy into the replay; returns metrics."""
        key, k_col = jax.random.split(state.key)
        carry, traj = self.collect(state.tokenizer, state.policy.params, CollectCarry(state.env, state.mem, k_col))
        replay = self._add(state.replay, traj)
        ends = np.asarray(traj["terminated"] | traj["truncated"])
        returns = np.asarray(traj["episode_return"])[ends]
        metrics = {"collect/episodes": float(ends.sum()), "collect/reward_sum": float(np.asarray(traj["reward"]).sum())}
        if returns.size:  # mean return of the training episodes (life-loss ends) finished in this epoch
            metrics["collect/return"] = float(returns.mean())
        n = self.config.collect_steps * self.config.num_envs
        return state.replace(replay=replay, env=carry.env, mem=carry.mem, key=key,
                             env_steps=state.env_steps + n), metrics

    def _add_impl(self, replay, traj):
        return rb.add(replay, traj["obs"], traj["action"], traj["reward"], traj["terminated"], traj["truncated"])

    # ------------------------------------------------------------------ the three training steps

    def _tokenizer_step(self, tok_state, replay, key):
        k_s, k_t = jax.random.split(key)
        frames = parallel.constrain_batch(rb.sample_frames(replay, k_s, self.config.tokenizer.batch_size), self.mesh)
        return self.tokenizer.train_step_inline(tok_state, frames.astype(jnp.float32) / 255.0, k_t)

    def _world_model_step(self, wm_state, tok_state, replay, key, token_cache=None):
        cfg = self.config.world_model
        k_s, k_t = jax.random.split(key)
        seg = rb.sample_segments(replay, k_s, cfg.batch_size, cfg.context_steps, tokens=token_cache)
        seg = parallel.constrain_batch(seg, self.mesh)  # segments split over the devices (identity without a mesh)
        tokens = seg.frames if token_cache is not None else self.tokens(tok_state, seg.frames)
        batch = wm.WorldModelBatch(tokens=tokens, actions=seg.actions,
                                   rewards=seg.rewards, dones=seg.terminated, mask=seg.mask)
        return wm.train_step(wm_state, parallel.constrain_batch(batch, self.mesh), k_t)

    def _world_model_step_cached(self, wm_state, token_cache, replay, key):
        return self._world_model_step(wm_state, None, replay, key, token_cache)

    def encode_chunk_size(self, capacity: int | None = None) -> int:
        """Slots per stream encoded by one compiled call of :meth:`encode_replay`."""
        cfg = self.config
        return max(1, min(cfg.encode_batch // cfg.num_envs, cfg.capacity if capacity is None else capacity))

    def encode_cost(self, held: int) -> int:
        """Frames :meth:`encode_replay` encodes for ``held`` stored steps per stream (whole chunks)."""
        c = self.encode_chunk_size()
        return -(-int(held) // c) * c * self.config.num_envs

    def on_the_fly_cost(self, world_model: bool, actor_critic: bool) -> int:
        """Frames the world-model and actor-critic steps of one epoch encode without the cache."""
        cfg = self.config
        n = cfg.world_model_steps * cfg.world_model.batch_size * cfg.world_model.context_steps if world_model else 0
        if actor_critic:
            n += cfg.actor_critic_steps * cfg.policy.batch_size * (cfg.policy.burn_in + 1)
        return n

    def _encode_chunk_impl(self, tok_state, replay, tokens, start):
        c = self.encode_chunk_size(replay.capacity)
        frames = jax.lax.dynamic_slice_in_dim(replay.frames, start, c, axis=1)  # (N, c, H, W, 3)
        if c % parallel.num_devices(self.mesh) == 0:  # the chunk's slots split over the devices
            frames = parallel.constrain_batch(frames, self.mesh, axis=1)
        new = self.tokens(tok_state, frames).astype(tokens.dtype)
        return jax.lax.dynamic_update_slice_in_dim(tokens, new, start, axis=1)  # start <= cap - c (encode_replay)

    def empty_token_cache(self) -> jax.Array:
        """A zero token cache (N, capacity, K) int32 for :meth:`encode_replay`."""
        cfg = self.config
        return jnp.zeros((cfg.num_envs, cfg.capacity, cfg.world_model.tokens_per_frame), jnp.int32)

    def encode_replay(self, tok_state, replay: rb.ReplayState, tokens: jax.Array | None = None) -> jax.Array:
        """Tokens (N, capacity, K) of every stored frame under ``tok_state``.

        Encodes the held slots ``[0, size)`` of every stream in compiled chunks (:meth:`encode_chunk_size`
        slots per stream, ``encode_batch`` frames in all); the last chunk may also cover a few never-written
        slots, whose tokens are never read (every sample of them is masked). ``tokens`` (donated) is the
        buffer to write into, e.g. the previous epoch's cache."""
        if tokens is None:
            tokens = self.empty_token_cache()
        held = int(rb.size(replay))
        c = self.encode_chunk_size(replay.capacity)
        for start in range(0, held, c):
            tokens = self._encode_chunk(tok_state, replay, tokens, jnp.asarray(min(start, replay.capacity - c),
                                                                               jnp.int32))
        return tokens

    def imagine(self, pol_params, wm_params, tok_state, replay, key, token_cache=None):
        """Burn-in over ``burn_in`` real frames, then ``horizon`` imagined steps: an :class:`ImaginedRollout`.
        With ``token_cache`` (:meth:`encode_replay`) the context's tokens are read from it."""
        cfg = self.config
        pc = cfg.policy
        k_s, k_i = jax.random.split(key)
        ctx = rb.sample_context(replay, k_s, pc.batch_size, pc.burn_in + 1, tokens=token_cache)
        ctx = parallel.constrain_batch(ctx, self.mesh)  # contexts split over the devices (identity without a mesh)
        with jax.named_scope("context_tokens"):
            tokens = ctx.frames if token_cache is not None else self.tokens(tok_state, ctx.frames)
        with jax.named_scope("burn_in"):  # scopes only label ops (benchmarks/profile_trace.py)
            mem = self.policy.burn_in_inline(pol_params, tokens[:, :-1], mask=ctx.mask[:, :-1])
        mem, tokens = parallel.constrain_batch((mem, tokens), self.mesh)
        fn = self.policy.policy_fn(pol_params, pc.temperature_train)
        with jax.named_scope("imagine"):
            roll = imagination.imagine(wm_params, fn, mem, tokens[:, -1:], jnp.zeros((pc.batch_size, 0), jnp.int32),
                              pc.horizon, k_i, cfg.imagine_temperature, cfg=cfg.world_model)
        return parallel.constrain_batch(
            ImaginedRollout(tokens=roll.tokens, actions=roll.actions, rewards=roll.rewards, dones=roll.dones, mem=mem),
            self.mesh)

    def _actor_critic_step(self, pol_state, wm_params, tok_state, replay, key, token_cache=None):
        k_i, k_t = jax.random.split(key)
        rollout = self.imagine(pol_state.params, wm_params, tok_state, replay, k_i, token_cache)
        return self.policy.train_step_inline(pol_state, rollout, k_t)

    def _actor_critic_step_cached(self, pol_state, wm_params, token_cache, replay, key):
        return self._actor_critic_step(pol_state, wm_params, None, replay, key, token_cache)

    def use_token_cache(self, epoch: int, replay: rb.ReplayState) -> bool:
        """Whether epoch ``epoch``'s world-model / actor-critic steps read the token cache (``token_cache``)."""
        cfg = self.config
        if cfg.token_cache != "auto":
            return cfg.token_cache == "always"
        wm_on = epoch > cfg.world_model_start and cfg.world_model_steps > 0
        ac_on = epoch > cfg.actor_critic_start and cfg.actor_critic_steps > 0
        return self.encode_cost(int(rb.size(replay))) < self.on_the_fly_cost(wm_on, ac_on)

    def train_epoch(self, state: TrainState) -> tuple[TrainState, dict]:
        """One IRIS epoch after collection: each component trains when ``epoch > its start``."""
        cfg = self.config
        epoch = int(state.epoch) + 1  # epochs count from 1
        metrics: dict[str, float] = {}
        key = state.key
        tok, wms, pol = state.tokenizer, state.world_model, state.policy
        phases = (("tokenizer", cfg.tokenizer_start, cfg.tokenizer_steps),
                  ("world_model", cfg.world_model_start, cfg.world_model_steps),
                  ("actor_critic", cfg.actor_critic_start, cfg.actor_critic_steps))
        cache, decided = None, False
        for name, start, steps in phases:
            if epoch <= start or steps == 0:
                continue
            if name != "tokenizer" and not decided:  # the tokenizer is done for this epoch
                decided = True
                if self.use_token_cache(epoch, state.replay):
                    cache = self.encode_replay(tok, state.replay)
            history = []
            for _ in range(steps):
                key, k = jax.random.split(key)
                if name == "tokenizer":
                    tok, m = self.tokenizer_step(tok, state.replay, k)
                elif name == "world_model":
                    if cache is not None:
                        wms, m = self.world_model_step_cached(wms, cache, state.replay, k)
                    else:
                        wms, m = self.world_model_step(wms, tok, state.replay, k)
                elif cache is not None:
                    pol, m = self.actor_critic_step_cached(pol, wms.params, cache, state.replay, k)
                else:
                    pol, m = self.actor_critic_step(pol, wms.params, tok, state.replay, k)
                history.append(m)
            history = jax.device_get(history)
            first = history[0]
            for k2 in first:
                metrics[f"{name}/{k2}"] = float(np.mean([np.float64(m[k2]) for m in history]))
            loss_key = {"tokenizer": "total", "world_model": "loss", "actor_critic": "loss"}[name]
            metrics[f"{name}/first_{loss_key}"] = float(first[loss_key])
        if cfg.policy.token_embedding == "codebook" and epoch > cfg.tokenizer_start:
            pol = pol.replace(params=self.policy.set_codebook(pol.params, tok.codebook.codes))
        return state.replace(tokenizer=tok, world_model=wms, policy=pol, key=key,
                             epoch=jnp.asarray(epoch, jnp.int32)), metrics

    # ------------------------------------------------------------------ whole epochs in one program (JAX games)

    #: The phases of an epoch: (name, the config key of its start epoch, of its step count, its loss metric).
    PHASES = (("tokenizer", "tokenizer_start", "tokenizer_steps", "total"),
              ("world_model", "world_model_start", "world_model_steps", "loss"),
              ("actor_critic", "actor_critic_start", "actor_critic_steps", "loss"))

    def _phase_fns(self, replay):
        """Each phase's ``(state, key) -> (state, metrics)`` on ``replay`` (tokens encoded on the fly)."""
        return {"tokenizer": lambda tok, wms, pol, k: (self._tokenizer_step(tok, replay, k), 0),
                "world_model": lambda tok, wms, pol, k: (self._world_model_step(wms, tok, replay, k), 1),
                "actor_critic": lambda tok, wms, pol, k: (self._actor_critic_step(pol, wms.params, tok, replay, k), 2)}

    def _epochs_impl(self, state: TrainState, n: int):
        """``n`` whole epochs as one ``lax.scan``: per epoch the collection (while ``epoch <= collect_epochs``),
        then the tokenizer, world-model and actor-critic updates, each phase under ``lax.cond`` on
        ``epoch > its start`` and its steps one ``lax.scan``; the key is split per update in the order of
        :meth:`train_epoch`. Returns the state and per-epoch metrics (leading axis ``n``): every phase's mean
        metrics and first loss with an ``<phase>/active`` flag, and the collection sums."""
        cfg = self.config
        steps_per_epoch = cfg.collect_steps * cfg.num_envs

        def collect(st):
            key, k_col = jax.random.split(st.key)
            carry, traj = self._collect(st.tokenizer, st.policy.params, CollectCarry(st.env, st.mem, k_col))
            ends = traj["terminated"] | traj["truncated"]
            m = {"episodes": ends.sum().astype(jnp.float32), "reward_sum": traj["reward"].sum().astype(jnp.float32),
                 "return_sum": jnp.where(ends, traj["episode_return"], 0.0).sum().astype(jnp.float32)}
            return st.replace(replay=self._add_impl(st.replay, traj), env=carry.env, mem=carry.mem, key=key,
                              env_steps=st.env_steps + steps_per_epoch), m

        def no_collect(st):
            return st, {"episodes": jnp.zeros((), jnp.float32), "reward_sum": jnp.zeros((), jnp.float32),
                        "return_sum": jnp.zeros((), jnp.float32)}

        def epoch_body(st: TrainState, _):
            epoch = st.epoch + 1
            st, cm = jax.lax.cond(epoch <= cfg.collect_epochs, collect, no_collect, st)
            out = {f"collect/{k}": v for k, v in cm.items()}
            out["collect/active"] = (epoch <= cfg.collect_epochs).astype(jnp.float32)
            models = [st.tokenizer, st.world_model, st.policy]
            key = st.key
            fns = self._phase_fns(st.replay)
            for name, start_key, steps_key, loss_key in self.PHASES:
                steps = getattr(cfg, steps_key)
                if steps == 0:
                    continue
                fn = fns[name]

                def run(args, fn=fn, steps=steps):
                    ms, key = args

                    def body(c, _):
                        ms, key = c
                        key, k = jax.random.split(key)
                        (new, m), slot = fn(*ms, k)
                        ms = list(ms)
                        ms[slot] = new
                        return (ms, key), m

                    (ms, key), hist = jax.lax.scan(body, (list(ms), key), None, length=steps)
                    return ms, key, hist

                hist_shape = jax.eval_shape(lambda a: run(a)[2], (models, key))
                skip = lambda args, hs=hist_shape: (list(args[0]), args[1],
                                                     jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), hs))
                active = epoch > getattr(cfg, start_key)
                models, key, hist = jax.lax.cond(active, run, skip, (models, key))
                for k2, v in hist.items():
                    out[f"{name}/{k2}"] = jnp.mean(v.astype(jnp.float32), axis=0)
                out[f"{name}/first_{loss_key}"] = hist[loss_key][0].astype(jnp.float32)
                out[f"{name}/active"] = active.astype(jnp.float32)
            tok, wms, pol = models
            if cfg.policy.token_embedding == "codebook":
                fresh = self.policy.set_codebook(pol.params, tok.codebook.codes)
                keep = epoch > cfg.tokenizer_start
                pol = pol.replace(params=jax.tree.map(lambda a, b: jnp.where(keep, a, b), fresh, pol.params))
            out["env_steps"] = st.env_steps.astype(jnp.float32)
            return st.replace(tokenizer=tok, world_model=wms, policy=pol, key=key, epoch=epoch), out

        return jax.lax.scan(epoch_body, state, None, length=n)

    def run_epochs(self, state: TrainState, n: int) -> tuple[TrainState, list[dict]]:
        """JAX games only: ``n`` epochs (collection and training) in one compiled program (no host callback,
        no host round trip between the phases). Returns the state and one metrics row per epoch with the keys
        :meth:`collect_epoch` + :meth:`train_epoch` give (phases that did not train that epoch left out).

        Differences from the per-epoch path (:meth:`collect_epoch` then :meth:`train_epoch`), both named: tokens
        are always encoded on the fly from the sampled frames (IRIS' way; ``token_cache`` applies to the per-epoch
        path only), and the two paths' results agree up to float rounding, not bit for bit (XLA fuses the
        programs differently)."""
        if self._run_epochs is None:
            raise ValueError(f"DartAgent.run_epochs: needs a JAX-native game ({', '.join(JAX_GAMES)}), "
                             f"got {self.config.game!r}")
        state, hist = self._run_epochs(state, int(n))
        hist = jax.device_get(hist)
        rows = []
        for i in range(int(n)):
            row: dict[str, float] = {}
            if hist["collect/active"][i] > 0:
                eps = float(hist["collect/episodes"][i])
                row["collect/episodes"] = eps
                row["collect/reward_sum"] = float(hist["collect/reward_sum"][i])
                if eps > 0:
                    row["collect/return"] = float(hist["collect/return_sum"][i]) / eps
            for name, *_ in self.PHASES:
                if hist.get(f"{name}/active", [0.0] * n)[i] > 0:
                    for k, v in hist.items():
                        if k.startswith(name + "/") and k != f"{name}/active":
                            row[k] = float(v[i])
            row["env_steps"] = float(hist["env_steps"][i])
            rows.append(row)
        return state, rows

    # ------------------------------------------------------------------ evaluation

    def _eval_scan(self, tok_state, pol_params, carry: CollectCarry, done: jax.Array, score: jax.Array,
                   ach: jax.Array):
        cfg = self.config
        n = cfg.eval_episodes
        zero = self.policy.initial_memory(n)

        def body(inner, _):
            c, done, score, ach = inner
            key, k_act = jax.random.split(c.key)
            action, mem = self._act(tok_state, pol_params, c.mem, c.env.obs, k_act, cfg.policy.temperature_test, 0.0)
            nxt = self.eval_env.step(c.env, action)
            end = nxt.terminated | nxt.truncated
            first_end = end & ~done
            score = jnp.where(first_end, nxt.info["episode_return"], score)
            if "achievements" in nxt.info:  # Crafter: what the finished episode unlocked
                ach = jnp.where(first_end[:, None], nxt.info["achievements"].astype(jnp.float32), ach)
            mem = jnp.where(end[:, None], zero, mem)
            return (CollectCarry(env=nxt, mem=mem, key=key), done | end, score, ach), None

        (carry, done, score, ach), _ = jax.lax.scan(body, (carry, done, score, ach), None, length=cfg.eval_chunk)
        return carry, done, score, ach

    def evaluate(self, state: TrainState, key: jax.Array) -> np.ndarray:
        """Test-mode returns of ``eval_episodes`` episodes (the first episode of each test emulator).

        For Crafter, :attr:`last_eval_achievements` is then the ``(eval_episodes, 22)`` 0/1 matrix of what
        each episode unlocked (``(eval_episodes, 0)`` for Atari), for the Crafter score."""
        n = self.config.eval_episodes
        k_env, k_act = jax.random.split(key)
        _ = self.eval_env  # builds the test emulators and their reset on first use
        carry = CollectCarry(env=self._eval_reset(k_env), mem=self.policy.initial_memory(n), key=k_act)
        done = jnp.zeros((n,), bool)
        score = jnp.zeros((n,), jnp.float32)
        n_ach = len(ACHIEVEMENTS) if self.config.game == "Crafter" else 0
        ach = jnp.zeros((n, n_ach), jnp.float32)
        while not bool(jnp.all(done)):
            carry, done, score, ach = self._eval_chunk(state.tokenizer, state.policy.params, carry, done, score, ach)
        self.last_eval_achievements = np.asarray(ach)
        return np.asarray(score, np.float64)

    def crafter_metrics(self) -> dict:
        """Success rate per achievement (percent of the last evaluation's episodes that unlocked it) and the
        Crafter score (Hafner 2021, Eq. 1) of the last :meth:`evaluate`; ``{}`` for Atari or before one."""
        ach = self.last_eval_achievements
        if ach is None or ach.shape[-1] == 0:
            return {}
        rates = 100.0 * (ach > 0).mean(axis=0)
        return {"crafter_score": float(crafter_score(rates)),
                "success_rates": {a: float(r) for a, r in zip(ACHIEVEMENTS, rates)}}

    # ------------------------------------------------------------------ analysis

    def attention_map(self, pol_params, tok_state, frames: jax.Array, ends: jax.Array):
        """Fig. 3.3: the policy's attention over ``n`` consecutive real steps, averaged over layers, heads and
        the steps: ``((K+2, K+2) map over [CLS, z^1..z^K, MEM], MEM share = map[0, -1])``.

        ``frames`` (n, 64, 64, 3) uint8 and ``ends`` (n,) bool (an episode ended at that step) are one stream's
        steps in order (e.g. :func:`jaxprior.dart.replay.stored_steps`); each step sees the MEM of the step
        before it, zeros at the start and after an episode end (as in collection). Compiled on first use.
        """
        if self._attention_map is None:
            policy = self.policy

            def run(params, tok, frames, ends):
                tokens = self.tokens(tok, frames)  # (n, K)
                # MEM entering step t: MEM_{t-1}, zeros at the start and after an episode end (as in collection)
                _, _, mems, _ = policy.unroll_inline(params, policy.initial_memory(1), tokens[None], None, False,
                                                     mask=~ends[None])
                prev = jnp.concatenate([policy.initial_memory(1), mems[0, :-1]], axis=0)
                prev = jnp.where(jnp.concatenate([jnp.zeros((1,), bool), ends[:-1]])[:, None], 0.0, prev)
                return policy.attention_map(params, prev, tokens)

            self._attention_map = self.jit(run)
        return self._attention_map(pol_params, tok_state, frames, ends)

    # ------------------------------------------------------------------ host snapshot

    def host_snapshot(self) -> np.ndarray:
        """The training emulators' complete host state as a uint8 array (pickled :meth:`AtariBatch.snapshot`)."""
        import pickle

        if self.config.jax_native:  # the worlds are arrays of the train state: nothing lives on the host
            return np.zeros((0,), np.uint8)
        return np.frombuffer(pickle.dumps(self.env.batch.snapshot()), np.uint8).copy()

    def restore_host(self, blob: np.ndarray) -> None:
        import pickle

        if self.config.jax_native:
            return
        self.env.batch.restore(pickle.loads(np.asarray(blob, np.uint8).tobytes()))
