"""DART world model: a GPT over interleaved observation and action tokens (thesis ch. 3, Sec. 3.3.2, Table 3.7).

Sequence layout (thesis Sec. 3.3.2; Micheli et al. 2023, IRIS). A step ``t`` of a trajectory is the K tokens
``z_t^1..z_t^K`` of the tokenized observation (VQ-VAE indices, Table 3.6: K = 16 of N = 512 codes) followed by
the action ``a_t``; a segment of T steps is the flat sequence::

    [z_1^1 .. z_1^K, a_1, z_2^1 .. z_2^K, a_2, ..., z_T^1 .. z_T^K, a_T]        T * (K + 1) positions

Observation tokens and actions have separate embedding tables (IRIS); :class:`~jaxprior.core.transformer.
CausalTransformer` adds the learned positional embedding (Table 3.7: 256-d, 10 layers, 4 heads, all dropouts
0.1, 20 steps x 17 tokens = 340 positions). Three heads read its output (each an IRIS-style
``Dense(D) -> ReLU -> Dense(out)``):

* observation head: the output at a position gives the logits of the *next* observation token, so
  ``z_t^{k+1}`` is predicted at ``z_t^k`` and ``z_{t+1}^1`` at ``a_t``; the output at the last observation
  token ``z_t^K`` (which would predict the action) is not used. ``z_1^1`` has no predecessor and no loss.
* reward head, at the action position ``a_t``: logits over the 3 classes of ``sign(r_t)`` in {-1, 0, +1}.
* termination head, at ``a_t``: logits over {continue, done} for ``d_t``.

This is the factorisation ``z_t^k ~ p(z_t^k | z_<t, a_<t, z_t^<k)``, ``r_t ~ p(r_t | z_<=t, a_<=t)``,
``d_t ~ p(d_t | z_<=t, a_<=t)`` of Sec. 3.3.2 with ``z_ct`` the transformer state.

Deviation from the thesis text: Sec. 3.3.2 says the reward is trained with mean squared error. Here, as in
IRIS (whose world model predicts sign(r)), the reward is a 3-class cross-entropy over ``sign(r)``: rewards of
Atari are clipped to their sign anyway and a classifier cannot blur +1 and -1 into 0. Every loss is a
cross-entropy, summed with weight 1 (IRIS).

Training (:func:`loss`, :func:`train_step`): AdamW (Loshchilov & Hutter 2019) with lr 1e-4, weight decay 0.01
and global-norm gradient clipping at 10 (Table 3.7; IRIS). Weight decay is applied to Dense kernels only, not
to biases, LayerNorm parameters, token/action embeddings or the positional table, as in minGPT and IRIS
(whose optimizer puts ``nn.Embedding`` and ``nn.LayerNorm`` in the no-decay group);
``WorldModelConfig.decay_embeddings=True`` also decays the embedding tables.

Imagination (:func:`jaxprior.dart.imagination.imagine`): a context of real frames is prefilled into a
:class:`KVCache`, then each of the
H steps asks the policy for an action from the current frame's tokens, decodes ``[z^K, a]`` into the cache,
reads reward and termination at the action position and samples the next frame's K tokens one by one through
:meth:`CausalTransformer.decode`. The whole rollout is one jit-compiled ``lax.scan`` (no Python loop over
steps). Cache overflow is handled like IRIS' ``WorldModelEnv``: when the next step would not fit into the
``max_len`` positions, the cache is emptied and refilled with the current frame alone (positions restart at 0)
before the step; the model then only sees that frame and what follows it. With ``C + H <= context_steps``
(e.g. a 1-frame context and H = 19, or C = 4 and H = 16 at the paper size) this never happens and the
imagined logits equal a full forward pass over the whole imagined segment.

Decode options (``WorldModelConfig.decode``):

* ``'sequential'`` (default; the thesis, IRIS and DART): everything above. An imagined step costs K + 1
  dependent GPT calls (``[z^K, a]``, then K - 1 single tokens), the dominant cost of a run on a GPU.
* ``'parallel'``: parallel observation prediction (POP; Cohen et al. 2024, "Improving Token-Based World Models
  with Parallel Observation Prediction", ICML, the REM agent). **A deviation beyond the thesis**, which (like
  IRIS) decodes sequentially. K learned prediction embeddings ``u_1..u_K`` (one per token slot; the
  positional embedding of the slot's frame position is added as for any input) stand in for the next
  frame's tokens: placed at the positions of ``z_{t+1}^1..z_{t+1}^K``, they attend to the whole real history
  ``z_<=t, a_<=t`` and causally to each other (slot k to slots 1..k: the chunkwise form REM computes them
  with), and no real token ever attends to them. The output at ``u_k`` gives the logits of ``z_{t+1}^k``, so
  ``z_{t+1}^k ~ p(z_{t+1}^k | z_<=t, a_<=t)``: the K tokens of a frame are conditionally independent given
  the history (the price of predicting them at once). Reward and termination stay at ``a_t``.

  Training (:func:`loss`) uses the straightforward layout: one sequence of the T(K+1) real inputs followed by
  T - 1 prediction blocks (frames 2..T), under the mask of :func:`parallel_training_layout`, in one pass; the
  token loss is the cross-entropy of the blocks' outputs against the next frames' real tokens (``z_1`` has
  none; the real observation positions carry no loss). REM's efficient layout instead runs the real
  sequence once and evaluates every block from the recurrent state after its history; for a transformer
  the equivalent is a second set of queries against each layer's real keys and values, which saves the
  block-to-block part of the score matrix (blocks see only themselves there). The one masked pass is kept
  because it reuses the transformer's single attention path and its mask can be checked against a fresh
  pass (tests/test_dart_decode.py); its price at the paper size is S = 340 + 19 x 16 = 644 inputs instead
  of 340, about 1.9x the dense and 3.6x the attention FLOPs of a sequential step
  (:func:`train_step_flops`).

  Imagination: prefill writes the whole context steps ``[z, a]`` (C - 1 of them); each step asks the policy
  for ``a_t``, writes ``[z_t^1..z_t^K, a_t]`` in one cached pass (reward and done at ``a_t``) and runs one
  read-only pass of ``u_1..u_K`` against the cache (:meth:`CausalTransformer.decode` with ``write=False``:
  the block is not written) whose K logits are sampled independently: 2 GPT calls per step instead of K + 1.
  Cache overflow as in the sequential rollout: before a step that would not fit (its K + 1 written positions
  plus the K looked ahead), the cache is emptied and the step restarts from the current frame; for K >= 2
  this happens before the same step as in the sequential rollout (for K = 1 one step earlier: the block
  needs the position the sequential decode leaves unused), and with ``C + H <= context_steps`` never.
  The imagined logits equal a full :func:`forward` pass over the imagined segment.

The thesis' imagination "stops on episode-end prediction" (Sec. 3.3.3). Shapes are static here, so the rollout
always runs H steps and returns the sampled ``dones`` (and their probabilities); the caller masks the steps
after the first done, as IRIS does.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from typing import Any, Literal, Optional

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from jaxprior.core.config import field, validate
from jaxprior.core.transformer import CausalTransformer, KVCache, TransformerConfig

__all__ = [
    "WorldModelConfig",
    "WorldModelNet",
    "WorldModelOutput",
    "WorldModelBatch",
    "WorldModelTrainState",
    "Rollout",
    "init",
    "forward",
    "loss",
    "make_optimizer",
    "decay_mask",
    "create_train_state",
    "train_step",
    "param_count",
    "train_step_flops",
    "parallel_training_layout",
    "check_shape",
    "check_int",
    "check_config",
]

_INIT_STD = 0.02  # GPT-2 / IRIS init of Dense kernels and embedding tables.
NUM_REWARD_CLASSES = 3  # sign(r) in {-1, 0, +1} -> class sign(r) + 1
NUM_DONE_CLASSES = 2


# --------------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class WorldModelConfig:
    """Hyper-parameters of the DART world model (thesis Table 3.7 and Table 3.6 for K and N).

    The transformer's fields are spelled out here (documented, overridable as ``embed_dim=...``) rather than
    nested as a :class:`TransformerConfig`, because its ``max_len`` must equal ``context_steps * (K + 1)``;
    :attr:`transformer` builds the matching :class:`TransformerConfig`.
    """

    num_actions: int = field(18, doc="Size of the discrete action set (18 = full ALE set; Atari 100k uses the "
                                     "game's minimal set).", low=1)
    tokens_per_frame: int = field(16, doc="Observation tokens per frame K (Table 3.6: 16 = a 4x4 grid).", low=1)
    vocab_size: int = field(512, doc="Observation token vocabulary N = tokenizer codebook size (Table 3.6).",
                            low=2)
    context_steps: int = field(20, doc="Steps the transformer sees at once; max_len = steps x (K + 1) "
                                       "(IRIS/DART: 20 x 17 = 340).", low=1)
    embed_dim: int = field(256, doc="Transformer width (Table 3.7 'embedding dimension').", low=1)
    num_layers: int = field(10, doc="Transformer layers (Table 3.7).", low=1)
    num_heads: int = field(4, doc="Attention heads (Table 3.7); must divide embed_dim.", low=1)
    mlp_ratio: int = field(4, doc="MLP hidden width as a multiple of embed_dim (GPT-2).", low=1)
    embed_dropout: float = field(0.1, doc="Embedding dropout (Table 3.7).", low=0.0, high=0.99)
    attention_dropout: float = field(0.1, doc="Attention-weight dropout (Table 3.7).", low=0.0, high=0.99)
    residual_dropout: float = field(0.1, doc="Residual dropout (Table 3.7).", low=0.0, high=0.99)
    dtype: Literal["float32", "bfloat16"] = field("float32", doc="Compute dtype of the transformer and heads "
                                                               "(parameters stay float32).")
    horizon: int = field(20, doc="Imagination steps H (Table 3.7); the caller passes it to imagine().", low=1)
    batch_size: int = field(64, doc="Segments per world-model batch (Table 3.7; IRIS: 64 x 20 steps).", low=1)
    learning_rate: float = field(1e-4, doc="AdamW step size (Table 3.7).", low=0.0)
    weight_decay: float = field(0.01, doc="AdamW decoupled weight decay on Dense kernels (Table 3.7).", low=0.0)
    decay_embeddings: bool = field(False, doc="Also decay the token/action embedding tables (minGPT and IRIS "
                                              "do not).")
    adam_b1: float = field(0.9, doc="Adam beta1 (IRIS: torch default).", low=0.0, high=1.0)
    adam_b2: float = field(0.999, doc="Adam beta2 (IRIS: torch default).", low=0.0, high=1.0)
    grad_clip: float = field(10.0, doc="Global gradient-norm clip (IRIS/DART: 10).", low=0.0)
    decode: Literal["sequential", "parallel"] = field(
        "sequential", doc="How a frame is predicted: 'sequential' = token by token (the thesis, IRIS: K+1 GPT "
                          "calls per imagined step); 'parallel' = parallel observation prediction (Cohen et al. "
                          "2024: K learned prediction tokens, 2 calls per step; a deviation from the thesis).")

    def __post_init__(self):
        validate(self)
        if self.embed_dim % self.num_heads != 0:
            raise ValueError(f"WorldModelConfig: embed_dim must be divisible by num_heads, got embed_dim="
                             f"{self.embed_dim}, num_heads={self.num_heads}")
        if self.decode == "parallel" and self.context_steps < 2:
            raise ValueError(f"WorldModelConfig: decode='parallel' needs context_steps >= 2 (a step and the "
                             f"prediction block of the next frame), got context_steps={self.context_steps}")

    @property
    def tokens_per_step(self) -> int:
        """K + 1: the observation tokens and the action of one step."""
        return self.tokens_per_frame + 1

    @property
    def max_len(self) -> int:
        """Transformer positions, context_steps * (K + 1)."""
        return self.context_steps * self.tokens_per_step

    @property
    def transformer(self) -> TransformerConfig:
        """The :class:`TransformerConfig` of the decoder (at the default, paper size: Table 3.7, 256-d, 10 layers,
        4 heads, all dropouts 0.1, 20 x 17 positions)."""
        return TransformerConfig(embed_dim=self.embed_dim, num_layers=self.num_layers, num_heads=self.num_heads,
                                 mlp_ratio=self.mlp_ratio, dropout=self.residual_dropout,
                                 attention_dropout=self.attention_dropout, embed_dropout=self.embed_dropout,
                                 max_len=self.max_len, dtype=self.dtype)


# --------------------------------------------------------------------------------------------------
# Model
# --------------------------------------------------------------------------------------------------


@struct.dataclass
class WorldModelOutput:
    """Predictions of a full forward pass over T steps, aligned with their targets.

    token_logits: (B, T, K, N) float32; ``[:, t, k]`` are the logits of ``z_t^{k}`` (0-based) predicted from the
      previous position (``[:, 0, 0]`` has no previous position and is all zeros; it carries no loss). With
      ``decode='parallel'``, ``[:, t]`` comes from the prediction block of frame t and ``[:, 0]`` is all zeros.
    reward_logits: (B, T, 3) float32 over sign(r_t) + 1, read at the position of ``a_t``.
    done_logits: (B, T, 2) float32 over {continue, done} for d_t, read at the position of ``a_t``.
    """

    token_logits: jax.Array
    reward_logits: jax.Array
    done_logits: jax.Array


class _Head(nn.Module):
    """IRIS prediction head: Dense(D) -> ReLU -> Dense(out); float32 logits."""

    hidden: int
    out: int
    dtype: Any

    @nn.compact
    def __call__(self, x):
        init = nn.initializers.normal(_INIT_STD)
        h = nn.Dense(self.hidden, dtype=self.dtype, param_dtype=jnp.float32, kernel_init=init, name="hidden")(x)
        h = nn.relu(h)
        y = nn.Dense(self.out, dtype=self.dtype, param_dtype=jnp.float32, kernel_init=init, name="out")(h)
        return y.astype(jnp.float32)


class WorldModelNet(nn.Module):
    """Embeddings + :class:`CausalTransformer` + the three heads (see the module doc for the layout).

    Methods (all through ``apply(variables, ..., method=...)``):
      ``__call__(tokens (B,T,K) int, actions (B,T) int, deterministic=True) -> WorldModelOutput``.
      ``decode(x (B,t,D), cache) -> (y, cache)``: the transformer's cached decode.
      ``embed_tokens(tokens) / embed_actions(actions)``: the two embedding tables.
      ``prefill(tokens (B,C,K), actions (B,C-1), cache)``: decodes every context position but the last
        frame's last token.
      ``step_action(last_token (B,), action (B,), cache) -> (next_token_logits (B,N), reward_logits,
        done_logits, cache)``: decodes ``[z^K, a]``.
      ``step_token(token (B,), cache) -> (next_token_logits (B,N), cache)``.
      With ``decode='parallel'`` (module doc, "Decode options") also ``prefill_steps``, ``step_frame``,
      ``predict_frame`` and the reference ``predict_next_frame``; ``__call__`` then runs the training layout
      of :func:`parallel_training_layout`.
    """

    config: WorldModelConfig

    def setup(self):
        c = self.config
        emb_init = nn.initializers.normal(_INIT_STD)
        self.token_embed = nn.Embed(c.vocab_size, c.embed_dim, embedding_init=emb_init)
        self.action_embed = nn.Embed(c.num_actions, c.embed_dim, embedding_init=emb_init)
        self.transformer = CausalTransformer(c.transformer)
        dtype = c.transformer.compute_dtype
        self.obs_head = _Head(c.embed_dim, c.vocab_size, dtype)
        self.reward_head = _Head(c.embed_dim, NUM_REWARD_CLASSES, dtype)
        self.done_head = _Head(c.embed_dim, NUM_DONE_CLASSES, dtype)
        if c.decode == "parallel":  # u_1..u_K of parallel observation prediction (one per token slot)
            self.prediction_embed = nn.Embed(c.tokens_per_frame, c.embed_dim, embedding_init=emb_init)

    def embed_tokens(self, tokens):
        return self.token_embed(tokens)

    def embed_actions(self, actions):
        return self.action_embed(actions)

    def _interleave(self, tokens, actions):
        """(B,T,K), (B,T) -> (B, T*(K+1), D)."""
        b, t, k = tokens.shape
        x = jnp.concatenate([self.token_embed(tokens), self.action_embed(actions)[:, :, None]], axis=2)
        return x.reshape(b, t * (k + 1), self.config.embed_dim)

    def _prediction_tokens(self, batch: int, blocks: int):
        """The K prediction embeddings repeated for ``blocks`` frames: (B, blocks * K, D)."""
        k = self.config.tokens_per_frame
        u = self.prediction_embed(jnp.arange(k, dtype=jnp.int32))
        return jnp.broadcast_to(jnp.tile(u, (blocks, 1))[None], (batch, blocks * k, self.config.embed_dim))

    def __call__(self, tokens, actions, deterministic: bool = True) -> WorldModelOutput:
        c = self.config
        if c.decode == "parallel":
            return self._parallel_call(tokens, actions, deterministic)
        b, t, k = tokens.shape
        y = self.transformer(self._interleave(tokens, actions), deterministic=deterministic)
        y = y.reshape(b, t, k + 1, c.embed_dim)
        at_action = y[:, :, k]
        # Next-token logits from every position but the last observation token of each frame.
        from_obs = self.obs_head(y[:, :, : k - 1])                    # predicts z_t^{2..K}
        from_action = self.obs_head(at_action)                        # predicts z_{t+1}^1
        first = jnp.concatenate([jnp.zeros_like(from_action[:, :1]), from_action[:, :-1]], axis=1)
        token_logits = jnp.concatenate([first[:, :, None], from_obs], axis=2)
        return WorldModelOutput(token_logits=token_logits, reward_logits=self.reward_head(at_action),
                                done_logits=self.done_head(at_action))

    def _parallel_call(self, tokens, actions, deterministic: bool) -> WorldModelOutput:
        """Training layout of ``decode='parallel'``: the T real steps, then T - 1 prediction blocks (frames
        2..T) under the mask of :func:`parallel_training_layout`; frame 1 has no block and no token logits."""
        c = self.config
        b, t, k = tokens.shape
        real = t * (k + 1)
        x = self._interleave(tokens, actions)
        if t > 1:
            x = jnp.concatenate([x, self._prediction_tokens(b, t - 1).astype(x.dtype)], axis=1)
        positions, mask = parallel_training_layout(t, k)
        y = self.transformer(x, deterministic=deterministic, positions=positions, mask=mask)
        at_action = y[:, :real].reshape(b, t, k + 1, c.embed_dim)[:, :, k]
        first = jnp.zeros((b, 1, k, c.vocab_size), jnp.float32)
        if t > 1:
            predicted = self.obs_head(y[:, real:].reshape(b, t - 1, k, c.embed_dim))   # frames 2..T
            token_logits = jnp.concatenate([first, predicted], axis=1)
        else:
            token_logits = first
        return WorldModelOutput(token_logits=token_logits, reward_logits=self.reward_head(at_action),
                                done_logits=self.done_head(at_action))

    def prefill_steps(self, tokens, actions, cache: KVCache):
        """``decode='parallel'``: writes whole steps ``[z^1..z^K, a]`` of tokens (B,n,K), actions (B,n)."""
        if tokens.shape[1] == 0:
            return cache
        _, cache = self.transformer.decode(self._interleave(tokens, actions), cache, deterministic=True)
        return cache

    def step_frame(self, frame, action, cache: KVCache):
        """``decode='parallel'``: writes ``[z^1..z^K, a]`` (frame (B,K), action (B,)) into the cache; returns
        (reward_logits, done_logits, cache) read at the action position."""
        x = jnp.concatenate([self.token_embed(frame), self.action_embed(action)[:, None]], axis=1)
        y, cache = self.transformer.decode(x, cache, deterministic=True)
        h = y[:, -1]
        return self.reward_head(h), self.done_head(h), cache

    def predict_frame(self, cache: KVCache):
        """``decode='parallel'``: logits (B,K,N) of the next frame's K tokens from one read-only pass of the
        prediction tokens against the cache (placed at the next K positions, not written)."""
        u = self._prediction_tokens(cache.keys.shape[1], 1)
        y, _ = self.transformer.decode(u, cache, deterministic=True, write=False)
        return self.obs_head(y)

    def predict_next_frame(self, tokens, actions):
        """``decode='parallel'``, reference path: logits (B,K,N) of frame F+1 after F whole steps (tokens
        (B,F,K), actions (B,F)) from one plain causal pass over ``[steps, u_1..u_K]`` (no explicit mask)."""
        b = tokens.shape[0]
        x = jnp.concatenate([self._interleave(tokens, actions), self._prediction_tokens(b, 1)], axis=1)
        k = self.config.tokens_per_frame
        return self.obs_head(self.transformer(x, deterministic=True)[:, -k:])

    def decode(self, x, cache: KVCache):
        return self.transformer.decode(x, cache, deterministic=True)

    def prefill(self, tokens, actions, cache: KVCache):
        b, n, k = tokens.shape
        steps = jnp.concatenate([self.token_embed(tokens[:, :-1]), self.action_embed(actions)[:, :, None]], axis=2)
        d = self.config.embed_dim
        x = jnp.concatenate([steps.reshape(b, (n - 1) * (k + 1), d), self.token_embed(tokens[:, -1, : k - 1])],
                            axis=1)
        if x.shape[1] == 0:
            return cache
        _, cache = self.transformer.decode(x, cache, deterministic=True)
        return cache

    def step_action(self, last_token, action, cache: KVCache):
        x = jnp.stack([self.token_embed(last_token), self.action_embed(action)], axis=1)
        y, cache = self.transformer.decode(x, cache, deterministic=True)
        h = y[:, 1]
        return self.obs_head(h), self.reward_head(h), self.done_head(h), cache

    def step_token(self, token, cache: KVCache):
        y, cache = self.transformer.decode(self.token_embed(token)[:, None], cache, deterministic=True)
        return self.obs_head(y[:, 0]), cache


# --------------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------------


def _concrete(x) -> Optional[np.ndarray]:
    """``np.asarray(x)`` when x holds values (outside a trace), else None."""
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def check_shape(where: str, name: str, x, shape: tuple, meaning: str) -> None:
    got = tuple(jnp.shape(x))
    if len(got) != len(shape) or any(s is not None and g != s for g, s in zip(got, shape)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{where}: {name} must have shape {want} {meaning}, got shape {got}")


def check_int(where: str, name: str, x, high: int, what: str) -> None:
    dtype = jnp.result_type(x)
    if not jnp.issubdtype(dtype, jnp.integer):
        raise ValueError(f"{where}: {name} must be an integer array of {what}, got dtype {dtype}")
    values = _concrete(x)
    if values is not None and values.size and (values.min() < 0 or values.max() >= high):
        raise ValueError(f"{where}: {name} must lie in [0, {high}) ({what}), got values in "
                         f"[{values.min()}, {values.max()}]")


def _check_sequence(where: str, cfg: WorldModelConfig, tokens, actions) -> tuple[int, int]:
    k = cfg.tokens_per_frame
    check_shape(where, "tokens", tokens, (None, None, k), f"(batch, steps, K={k} tokens_per_frame)")
    b, t, _ = tokens.shape
    if not 1 <= t <= cfg.context_steps:
        raise ValueError(f"{where}: tokens must have 1..{cfg.context_steps} steps (context_steps), got {t}")
    check_shape(where, "actions", actions, (b, t), "(batch, steps) like tokens")
    check_int(where, "tokens", tokens, cfg.vocab_size, "observation token ids, vocab_size")
    check_int(where, "actions", actions, cfg.num_actions, "action ids, num_actions")
    return b, t


def check_config(where: str, cfg) -> None:
    if not isinstance(cfg, WorldModelConfig):
        raise TypeError(f"{where}: cfg must be a WorldModelConfig, got {type(cfg).__name__}")


# --------------------------------------------------------------------------------------------------
# Parallel observation prediction: the training layout
# --------------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def parallel_training_layout(steps: int, tokens_per_frame: int) -> tuple[np.ndarray, np.ndarray]:
    """Position ids and attention mask of the ``decode='parallel'`` training sequence (module doc).

    The sequence is the ``R = T(K+1)`` real inputs ``[z_1, a_1, ..., z_T, a_T]`` followed by ``T - 1``
    prediction blocks of K inputs, block ``f`` (f = 2..T) standing in for ``z_f``:

    * positions: real input i at i; block f's slot k at the position of ``z_f^k``, ``(f-1)(K+1) + k - 1``;
    * mask (query, key): real inputs attend causally to real inputs only (never to a prediction input);
      block f attends to every real input of steps 1..f-1 (``z_<f, a_<f``) and causally within itself
      (slot k to slots 1..k, as in the chunkwise form of Cohen et al. 2024), to nothing else.

    So each block computes exactly what :meth:`WorldModelNet.predict_next_frame` computes from its history,
    and the real outputs are those of the sequential model's pass. Returns read-only numpy arrays
    ``positions`` (S,) int32 and ``mask`` (S, S) bool, ``S = T(K+1) + (T-1)K``.
    """
    t, k = int(steps), int(tokens_per_frame)
    if t < 1 or k < 1:
        raise ValueError(f"parallel_training_layout: steps and tokens_per_frame must be >= 1, got {steps}, "
                         f"{tokens_per_frame}")
    real = t * (k + 1)
    size = real + (t - 1) * k
    blocks = (np.arange(1, t)[:, None] * (k + 1) + np.arange(k)[None, :]).reshape(-1)
    positions = np.concatenate([np.arange(real), blocks]).astype(np.int32)
    mask = np.zeros((size, size), bool)
    mask[:real, :real] = np.tril(np.ones((real, real), bool))
    within = np.tril(np.ones((k, k), bool))
    for f in range(1, t):  # 0-based frame index f: the block for z_{f+1} in 1-based terms
        rows = slice(real + (f - 1) * k, real + f * k)
        mask[rows, : f * (k + 1)] = True
        mask[rows, rows] = within
    positions.setflags(write=False)
    mask.setflags(write=False)
    return positions, mask


# --------------------------------------------------------------------------------------------------
# Pure functions
# --------------------------------------------------------------------------------------------------


def init(key: jax.Array, cfg: WorldModelConfig) -> dict:
    """Initial variables ``{'params': ...}`` of :class:`WorldModelNet` for ``cfg`` (jit-compiled)."""
    check_config("world_model.init", cfg)
    return _init(key, cfg=cfg)


@functools.partial(jax.jit, static_argnames=("cfg",))
def _init(key, *, cfg):
    k = cfg.tokens_per_frame
    steps = 2 if cfg.decode == "parallel" else 1  # two steps: the first prediction block creates u_1..u_K
    return WorldModelNet(cfg).init(key, jnp.zeros((1, steps, k), jnp.int32), jnp.zeros((1, steps), jnp.int32))


@functools.partial(jax.jit, static_argnames=("cfg", "deterministic"))
def _forward(params, tokens, actions, key, *, cfg, deterministic):
    model = WorldModelNet(cfg)
    if deterministic:
        return model.apply(params, tokens, actions, deterministic=True)
    return model.apply(params, tokens, actions, deterministic=False, rngs={"dropout": key})


def forward(params, tokens, actions, *, cfg: WorldModelConfig, key: Optional[jax.Array] = None
            ) -> WorldModelOutput:
    """Full forward pass over ``tokens (B,T,K)`` and ``actions (B,T)``, T <= context_steps (jit-compiled).

    ``key=None`` runs without dropout; a key enables dropout (training mode).
    """
    check_config("world_model.forward", cfg)
    _check_sequence("world_model.forward", cfg, tokens, actions)
    deterministic = key is None
    return _forward(params, tokens, actions, jax.random.key(0) if deterministic else key, cfg=cfg,
                    deterministic=deterministic)


def _masked_ce(logits, labels, weights):
    """Mean cross-entropy and accuracy over the positions with weight 1 (0 when there are none)."""
    ce = optax.softmax_cross_entropy_with_integer_labels(logits, labels)
    hit = (jnp.argmax(logits, axis=-1) == labels).astype(jnp.float32)
    n = jnp.maximum(jnp.sum(weights), 1.0)
    return jnp.sum(ce * weights) / n, jnp.sum(hit * weights) / n


def loss(params, tokens, actions, rewards, dones, mask, key: Optional[jax.Array], *, cfg: WorldModelConfig
         ) -> tuple[jax.Array, dict]:
    """World-model loss of a batch of segments (thesis Sec. 3.3.2; IRIS).

    Args:
      tokens: (B, T, K) int observation tokens; actions: (B, T) int; rewards: (B, T) float (only the sign is
        used); dones: (B, T) bool/int/float (> 0.5 = episode ended at this step); mask: (B, T) bool, False on
        padding steps. Padding should follow the valid steps (causal attention then never lets padding
        influence a valid prediction).
      key: dropout key, or None for a deterministic loss.
    Returns:
      ``(total, metrics)``: total = token CE + reward CE + done CE. A token target counts where its own step is
      valid (``z_1^1`` never counts; with ``decode='parallel'`` no token of ``z_1``, and the token CE is that
      of the prediction blocks against the next frames' real tokens); reward/done targets where the step is
      valid. ``metrics`` holds the
      three losses and greedy accuracies (``token_loss, reward_loss, done_loss, token_accuracy,
      reward_accuracy, done_accuracy``) and ``loss``.
    """
    where = "world_model.loss"
    check_config(where, cfg)
    b, t = _check_sequence(where, cfg, tokens, actions)
    for name, x in (("rewards", rewards), ("dones", dones), ("mask", mask)):
        check_shape(where, name, x, (b, t), "(batch, steps) like actions")
    if jnp.result_type(mask) != jnp.bool_:
        raise ValueError(f"{where}: mask must be a bool array (True = valid step), got dtype {jnp.result_type(mask)}")
    deterministic = key is None
    return _loss(params, tokens, actions, rewards, dones, mask, jax.random.key(0) if deterministic else key,
                 cfg=cfg, deterministic=deterministic)


@functools.partial(jax.jit, static_argnames=("cfg", "deterministic"))
def _loss(params, tokens, actions, rewards, dones, mask, key, *, cfg, deterministic):
    b, t, k = tokens.shape
    out = _forward(params, tokens, actions, key, cfg=cfg, deterministic=deterministic)
    valid = mask.astype(jnp.float32)
    token_w = jnp.broadcast_to(valid[:, :, None], (b, t, k))
    # z_1^1 has no predecessor; with decode='parallel' no token of z_1 is predicted (no prediction block).
    token_w = token_w.at[:, 0, 0].set(0.0) if cfg.decode == "sequential" else token_w.at[:, 0].set(0.0)
    token_loss, token_acc = _masked_ce(out.token_logits, tokens, token_w)
    reward_labels = (jnp.sign(rewards.astype(jnp.float32)) + 1.0).astype(jnp.int32)
    reward_loss, reward_acc = _masked_ce(out.reward_logits, reward_labels, valid)
    done_labels = (dones.astype(jnp.float32) > 0.5).astype(jnp.int32)
    done_loss, done_acc = _masked_ce(out.done_logits, done_labels, valid)
    total = token_loss + reward_loss + done_loss
    metrics = dict(loss=total, token_loss=token_loss, reward_loss=reward_loss, done_loss=done_loss,
                   token_accuracy=token_acc, reward_accuracy=reward_acc, done_accuracy=done_acc)
    return total, metrics


def decay_mask(params, decay_embeddings: bool = False):
    """Pytree of bools, True on the leaves AdamW decays: Dense ``kernel`` leaves (and ``embedding`` tables
    when ``decay_embeddings``); False on biases, LayerNorm scales/biases and the positional table."""
    names = ("kernel", "embedding") if decay_embeddings else ("kernel",)

    def leaf(path, _):
        last = path[-1]
        return getattr(last, "key", getattr(last, "name", None)) in names

    return jax.tree_util.tree_map_with_path(leaf, params)


def make_optimizer(cfg: WorldModelConfig) -> optax.GradientTransformation:
    """Global-norm clip (``grad_clip``) then AdamW with decay on :func:`decay_mask` leaves (Table 3.7; IRIS)."""
    check_config("world_model.make_optimizer", cfg)
    return optax.chain(
        optax.clip_by_global_norm(cfg.grad_clip),
        optax.adamw(cfg.learning_rate, b1=cfg.adam_b1, b2=cfg.adam_b2, weight_decay=cfg.weight_decay,
                    mask=functools.partial(decay_mask, decay_embeddings=cfg.decay_embeddings)),
    )


@struct.dataclass
class WorldModelBatch:
    """A batch of segments for :func:`train_step`: tokens (B,T,K) int, actions (B,T) int, rewards (B,T) float,
    dones (B,T), mask (B,T) bool (see :func:`loss`)."""

    tokens: jax.Array
    actions: jax.Array
    rewards: jax.Array
    dones: jax.Array
    mask: jax.Array


@struct.dataclass
class WorldModelTrainState:
    """Parameters, optimizer state and update count; ``cfg`` and ``tx`` are static (part of the tree structure)."""

    step: jax.Array
    params: Any
    opt_state: Any
    cfg: WorldModelConfig = struct.field(pytree_node=False)
    tx: optax.GradientTransformation = struct.field(pytree_node=False)


def create_train_state(key: jax.Array, cfg: WorldModelConfig) -> WorldModelTrainState:
    """Fresh parameters (:func:`init`) and the :func:`make_optimizer` state."""
    params = init(key, cfg)
    tx = make_optimizer(cfg)
    return WorldModelTrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=jax.jit(tx.init)(params),
                                cfg=cfg, tx=tx)


_BATCH_KEYS = ("tokens", "actions", "rewards", "dones", "mask")


def _as_batch(batch) -> WorldModelBatch:
    if isinstance(batch, WorldModelBatch):
        return batch
    if isinstance(batch, Mapping):
        missing = [k for k in _BATCH_KEYS if k not in batch]
        if missing:
            raise ValueError(f"world_model.train_step: batch is missing key(s) {missing}; expected keys "
                             f"{list(_BATCH_KEYS)}, got {sorted(batch)}")
        return WorldModelBatch(**{k: batch[k] for k in _BATCH_KEYS})
    raise TypeError(f"world_model.train_step: batch must be a WorldModelBatch or a mapping with keys "
                    f"{list(_BATCH_KEYS)}, got {type(batch).__name__}")


# optax >= 0.2.5 has optax.tree.norm; older versions only optax.global_norm (deprecated since).
_tree_norm = getattr(getattr(optax, "tree", None), "norm", None) or optax.global_norm


@jax.jit
def _train_step(state: WorldModelTrainState, batch: WorldModelBatch, key: jax.Array):
    def objective(params):
        return loss(params, batch.tokens, batch.actions, batch.rewards, batch.dones, batch.mask, key,
                    cfg=state.cfg)

    (_, metrics), grads = jax.value_and_grad(objective, has_aux=True)(state.params)
    updates, opt_state = state.tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    metrics = dict(metrics, grad_norm=_tree_norm(grads))
    return state.replace(step=state.step + 1, params=params, opt_state=opt_state), metrics


def train_step(state: WorldModelTrainState, batch, key: jax.Array):
    """One AdamW update on :func:`loss` with dropout from ``key``; jit-compiled (one compile per batch shape).

    ``batch`` is a :class:`WorldModelBatch` or a mapping with keys tokens/actions/rewards/dones/mask.
    Returns ``(new_state, metrics)``; metrics are those of :func:`loss` plus ``grad_norm`` (before clipping).
    """
    return _train_step(state, _as_batch(batch), key)


# --------------------------------------------------------------------------------------------------
# Size and cost
# --------------------------------------------------------------------------------------------------


def param_count(params) -> int:
    """Number of scalar parameters in a pytree."""
    return int(sum(np.prod(np.shape(x)) for x in jax.tree.leaves(params)))


def train_step_flops(cfg: WorldModelConfig, batch_size: Optional[int] = None, steps: Optional[int] = None) -> dict:
    """Analytic FLOPs of one :func:`train_step` (forward + backward = 3 x forward; Kaplan et al. 2020).

    Counts multiply-adds as 2 FLOPs: every Dense kernel (transformer blocks at all T(K+1) positions, the
    observation head at the K positions per step it reads, the reward/done heads at the action position) and
    attention's two matrix products over the full (masked) T(K+1) x T(K+1) score matrix, as computed; with
    ``cfg.decode == 'parallel'`` over the S = T(K+1) + (T-1)K inputs of :func:`parallel_training_layout`.
    Embedding lookups, softmax, LayerNorm, GELU and the optimizer are ignored.
    Returns a dict with ``forward``, ``train`` (= 3 x forward), ``tokens`` per batch and their parts.
    """
    b = cfg.batch_size if batch_size is None else batch_size
    t = cfg.context_steps if steps is None else steps
    d, k, n, r = cfg.embed_dim, cfg.tokens_per_frame, cfg.vocab_size, cfg.mlp_ratio
    positions = t * (k + 1)
    predicted = k * t  # observation-head positions
    if cfg.decode == "parallel":  # + the T - 1 prediction blocks of parallel_training_layout
        positions += (t - 1) * k
        predicted = k * (t - 1)
    block = 3 * d * d + d * d + 2 * r * d * d           # qkv, proj, mlp_in, mlp_out kernels
    dense = 2 * cfg.num_layers * block * positions
    attention = 2 * 2 * cfg.num_layers * positions * positions * d
    head = lambda out: d * d + d * out
    heads = 2 * (head(n) * predicted + (head(NUM_REWARD_CLASSES) + head(NUM_DONE_CLASSES)) * t)
    forward_flops = b * (dense + attention + heads)
    return dict(tokens=b * positions, dense=b * dense, attention=b * attention, heads=b * heads,
                forward=forward_flops, train=3 * forward_flops)
