"""DART's transformer policy and its actor-critic trained in imagination (thesis ch. 3, §3.3.3, Eq. 3.2-3.3,
Table 3.8; Fig. 3.1, Fig. 3.3, Table 3.2).

At every step the policy reads the K discrete tokens ``z_t^1..z_t^K`` of the current (real or imagined)
observation and the memory token of the previous step (Eq. 3.2)::

    out = [CLS, e(z_t^1), ..., e(z_t^K), MEM_{t-1}] + E_pos
    out = out + MSA(LN(out)); out = out + MLP(LN(out))          x L          (Eq. 3.3)
    h_t = out[CLS];  MEM_t = h_t                                                (Eq. 3.3)
    a_t ~ Categorical(Actor(h_t) / T);  v_t = Critic(h_t)

The encoder is :class:`jaxprior.core.transformer.BidirectionalEncoder` (CLS as its one learned prefix token,
MEM as its extra token). Actor and critic are linear heads on ``h_t``.

Actor-critic objective (§3.3.3: "we follow a similar objective function as IRIS and DreamerV2"; Micheli et
al. 2023, Hafner et al. 2021): on an imagined trajectory of H steps with observation tokens ``z_0..z_H``,
actions ``a_0..a_{H-1}``, rewards ``r_t`` and episode ends ``d_t``, the policy is re-run over the whole
sequence from the initial memory (so gradients flow through the MEM chain) to get ``π(·|h_t)`` and
``v_t`` for ``t = 0..H``; then (with :func:`jaxprior.core.rl.lambda_returns`, γ = 0.995, λ = 0.95)::

    G_t   = λ-return of (r_t, v_{t+1}, d_t)                 (no bootstrap past an episode end)
    L_V   = mean_t (v_t - sg(G_t))^2
    L_π   = -mean_t log π(a_t|h_t) · sg(G_t - v_t)  -  η · mean_t H[π(·|h_t)]     η = 0.001
    L     = L_π + L_V

The optimiser is Adam (lr 1e-4) after global-norm clipping at 10 (the IRIS schedule, Micheli et al. 2023).

Deviations and choices (the thesis leaves these open or we had to pick):

* **Token embeddings.** §3.3.3 says the input is "the embedding of K-th index token from the codebook".
  ``token_embedding='learned'`` (default) gives the policy its own (N, D) table, trained with the policy,
  so the policy does not have to follow the tokenizer's codebook while that still trains (IRIS and DART
  train tokenizer and policy in the same epochs). ``token_embedding='codebook'`` is the literal reading:
  the tokenizer's codebook vectors (N, d) are stored in the params (``params['params']['codebook']``),
  never trained by the policy (the lookup is under ``stop_gradient``; Adam leaves a zero-gradient leaf
  exactly unchanged), refreshed by :meth:`DartPolicy.set_codebook`, and projected by a learned linear map
  to D when d != D (Table 3.6 d = 512 = Table 3.8 D, so no projection in the paper configuration).
* **Final LayerNorm.** ``h_t`` is read after the encoder's final LayerNorm (see BidirectionalEncoder's own
  note: MEM is fed back every step and an un-normalised residual stream could grow).
* **Initial memory.** ``MEM_{-1}`` is the zero vector (the thesis does not say); :meth:`burn_in` runs the
  policy over real context frames before imagination starts (as IRIS does for its LSTM; burn-in length 20).
* **Episode ends in imagination.** "The imagination process unfolds for a duration of H steps, stopping on
  episode-end prediction" (§3.3.3). The world model keeps generating a fixed H steps (static shapes), so
  the loss weights step t by ``prod_{s<t}(1 - d_s)``: steps after the first predicted end count zero.
* **Sampling temperature.** Actions are drawn from ``softmax(logits / T)``, T = 1.0 in training, 0.5 at test
  (Table 3.8). The loss uses ``logits / temperature_train`` so it scores the distribution that acted.
* **Masked-memory ablation** (Table 3.2 "Masked Memory"): ``memory='masked'`` zeroes the MEM input and
  removes it from attention, so the policy sees only the current observation.
* **Random observation-token masking** (Table 3.2, 25/50/75/100 %): with ``obs_mask_ratio = r``, exactly
  ``round(r K)`` of the K tokens, drawn at random per example, are removed from attention (the thesis gives
  the percentage, not the sampling law; an exact count makes 100 % mask every token). Applied when
  ``train=True`` (the loss re-run and any acting with ``train=True``); ``obs_mask_at_test=True`` also masks
  at ``train=False``.
* **w/o PE** (Table 3.2): ``positional_encoding=False`` drops E_pos; the encoder is then equivariant to a
  permutation of the observation tokens and h_t (the CLS row) invariant to it.
* **Dropout in imagination.** :meth:`policy_fn` acts with ``train=False`` by default (no dropout); the loss
  re-run uses ``train=True`` with fresh dropout masks, as any dropout-regularised policy gradient does.
* **ε-greedy.** Table 3.8's ε = 0.01 is the exploration of real-environment collection;
  :meth:`policy_fn` takes it as an optional argument (0 in imagination).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Literal, Optional

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxprior.core import config as cfglib
from jaxprior.core.config import field
from jaxprior.core import rl
from jaxprior.core.transformer import BidirectionalEncoder, TransformerConfig, average_attention

__all__ = [
    "PolicyConfig",
    "PolicyNet",
    "ImaginedRollout",
    "ActorCriticState",
    "DartPolicy",
]


# ----------------------------------------------------------------------------------------------------
# Config
# ----------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Hyper-parameters of the DART policy and its actor-critic (defaults: thesis Table 3.8 / IRIS schedule)."""

    num_actions: int = field(doc="Number of discrete actions (the game's minimal action set).", low=1)
    vocab_size: int = field(512, doc="N: codebook size, number of distinct observation tokens (Table 3.6).", low=1)
    tokens_per_obs: int = field(16, doc="K: tokens per observation (Table 3.6).", low=1)
    token_embedding: Literal["learned", "codebook"] = field(
        "learned",
        doc="Observation-token embedding: the policy's own (N, D) table, or the tokenizer's frozen codebook "
        "vectors (Sec. 3.3.3 literal; set with DartPolicy.set_codebook).",
    )
    codebook_dim: int = field(
        512, doc="d: width of the tokenizer's codebook vectors (Table 3.6; used by token_embedding='codebook').",
        low=1,
    )
    embed_dim: int = field(512, doc="D: width of the policy encoder (Table 3.8).", low=1)
    num_layers: int = field(6, doc="L: pre-LN transformer blocks (Table 3.8).", low=1)
    num_heads: int = field(8, doc="Attention heads (Table 3.8); embed_dim must be divisible by it.", low=1)
    mlp_ratio: int = field(4, doc="MLP hidden width as a multiple of D (ViT's 4; not in the thesis).", low=1)
    dropout: float = field(
        0.2, doc="Dropout on embeddings, attention weights and residual branches (Table 3.8).", low=0.0, high=0.99
    )
    dtype: Literal["float32", "bfloat16"] = field("float32", doc="Compute dtype of the encoder (params stay f32).")
    positional_encoding: bool = field(True, doc="Add learned positional embeddings E_pos (False: Table 3.2 'w/o PE').")
    memory: Literal["on", "masked"] = field(
        "on", doc="MEM token: 'on' (Eq. 3.2) or 'masked' (zeroed and removed from attention, Table 3.2)."
    )
    obs_mask_ratio: float = field(
        0.0, doc="Fraction of the K observation tokens masked at random in training (Table 3.2: 0-1.0).",
        low=0.0, high=1.0,
    )
    obs_mask_at_test: bool = field(False, doc="Also mask observation tokens when train=False.")
    gamma: float = field(0.995, doc="Discount γ of the λ-returns (Table 3.8).", low=0.0, high=1.0)
    lam: float = field(0.95, doc="λ of the λ-returns (Table 3.8).", low=0.0, high=1.0)
    entropy_weight: float = field(0.001, doc="η: weight of the entropy bonus (IRIS schedule).", low=0.0)
    learning_rate: float = field(1e-4, doc="Adam step size (Table 3.8).", low=0.0)
    grad_clip: float = field(10.0, doc="Global-norm gradient clip (IRIS schedule).", low=0.0)
    horizon: int = field(20, doc="H: imagination steps per trajectory (Table 3.7).", low=1)
    burn_in: int = field(20, doc="Real context frames run through the policy before imagining (IRIS: 20).", low=0)
    batch_size: int = field(64, doc="Imagined trajectories per actor-critic update (Table 3.8).", low=1)
    temperature_train: float = field(1.0, doc="Sampling temperature in training/imagination (Table 3.8).", low=1e-6)
    temperature_test: float = field(0.5, doc="Sampling temperature at evaluation (Table 3.8).", low=1e-6)
    epsilon: float = field(0.01, doc="ε-greedy exploration of real-env collection (Table 3.8).", low=0.0, high=1.0)

    def __post_init__(self):
        cfglib.validate(self)
        if self.embed_dim % self.num_heads != 0:
            raise cfglib.ConfigError(
                f"PolicyConfig: embed_dim={self.embed_dim} must be divisible by num_heads={self.num_heads}"
            )

    @property
    def sequence_length(self) -> int:
        """K + 2: CLS, the K observation tokens and MEM (Table 3.8 "input tokens" 18 for K = 16)."""
        return self.tokens_per_obs + 2

    @property
    def num_masked_tokens(self) -> int:
        """round(obs_mask_ratio * K): observation tokens removed from attention when masking applies."""
        return int(round(self.obs_mask_ratio * self.tokens_per_obs))

    def encoder_config(self) -> TransformerConfig:
        """The :class:`TransformerConfig` of the encoder (one dropout rate for all three dropouts, Table 3.8)."""
        return TransformerConfig(
            embed_dim=self.embed_dim, num_layers=self.num_layers, num_heads=self.num_heads,
            mlp_ratio=self.mlp_ratio, dropout=self.dropout, attention_dropout=self.dropout,
            embed_dropout=self.dropout, max_len=self.sequence_length, dtype=self.dtype,
        )


# ----------------------------------------------------------------------------------------------------
# Network
# ----------------------------------------------------------------------------------------------------


class PolicyNet(nn.Module):
    """Token embedding + :class:`BidirectionalEncoder` + linear actor and critic heads (Eq. 3.2-3.3).

    ``__call__(tokens (B, K) int, mem (B, D), token_mask (B, K) bool or None, deterministic, return_attention)``
    returns ``(logits (B, A) f32, value (B,) f32, h (B, D) f32, y (B, K+2, D), attn or None)``.
    """

    config: PolicyConfig

    def setup(self):
        c = self.config
        if c.token_embedding == "learned":
            self.embed = nn.Embed(c.vocab_size, c.embed_dim, embedding_init=nn.initializers.normal(0.02))
        else:
            self.codebook = self.param("codebook", nn.initializers.normal(1.0), (c.vocab_size, c.codebook_dim),
                                       jnp.float32)
            if c.codebook_dim != c.embed_dim:
                self.codebook_proj = nn.Dense(c.embed_dim, kernel_init=nn.initializers.normal(0.02))
        self.encoder = BidirectionalEncoder(c.encoder_config(), num_prefix=1,
                                            use_pos_embedding=c.positional_encoding)
        self.actor = nn.Dense(c.num_actions, kernel_init=nn.initializers.normal(0.01),
                              bias_init=nn.initializers.zeros)
        self.critic = nn.Dense(1, kernel_init=nn.initializers.normal(0.01), bias_init=nn.initializers.zeros)

    def embed_tokens(self, tokens):
        c = self.config
        if c.token_embedding == "learned":
            return self.embed(tokens)
        vectors = jnp.take(jax.lax.stop_gradient(self.codebook), tokens, axis=0)
        return self.codebook_proj(vectors) if c.codebook_dim != c.embed_dim else vectors

    def __call__(self, tokens, mem, token_mask=None, *, deterministic: bool = True, return_attention: bool = False):
        c = self.config
        x = self.embed_tokens(tokens)
        b = tokens.shape[0]
        if c.memory == "masked":
            extra = jnp.zeros((b, 1, c.embed_dim), jnp.float32)
            extra_mask = jnp.zeros((b, 1), bool)
        else:
            extra = mem[:, None, :].astype(jnp.float32)
            extra_mask = None if token_mask is None else jnp.ones((b, 1), bool)
        out = self.encoder(x, extra, token_mask=token_mask, extra_mask=extra_mask, deterministic=deterministic,
                           return_attention=return_attention)
        y, attn = out if return_attention else (out, None)
        h = y[:, 0].astype(jnp.float32)
        logits = self.actor(h).astype(jnp.float32)
        value = self.critic(h)[:, 0].astype(jnp.float32)
        return logits, value, h, y, attn


# ----------------------------------------------------------------------------------------------------
# Data
# ----------------------------------------------------------------------------------------------------


@struct.dataclass
class ImaginedRollout:
    """One batch of imagined trajectories for :meth:`DartPolicy.actor_critic_loss` (batch-major).

    tokens: (B, H+1, K) int observation tokens z_0..z_H (z_H only feeds the bootstrap value v_H).
    actions: (B, H) int actions a_0..a_{H-1} taken by the policy in imagination.
    rewards: (B, H) float predicted rewards r_t (for a_t at z_t).
    dones: (B, H) predicted episode ends d_t (float/int/bool; 1 = the episode ended after step t).
    mem: (B, D) float MEM token the imagination started from (e.g. from :meth:`DartPolicy.burn_in`); data,
      not differentiated.
    """

    tokens: jax.Array
    actions: jax.Array
    rewards: jax.Array
    dones: jax.Array
    mem: jax.Array


@struct.dataclass
class ActorCriticState:
    """Parameters, Adam state and update counter of the actor-critic."""

    params: Any
    opt_state: Any
    step: jax.Array


# ----------------------------------------------------------------------------------------------------
# Policy
# ----------------------------------------------------------------------------------------------------


class DartPolicy:
    """Pure functions of the DART policy for one :class:`PolicyConfig` (the object only holds the config).

    Public entry points, all pure and jit/vmap-able. ``unroll``, ``burn_in``, ``actor_critic_loss`` and
    ``train_step`` (the ``lax.scan`` based ones) are jit-compiled per instance (the un-jitted bodies of
    ``unroll``, ``burn_in`` and ``train_step`` are ``unroll_inline``, ``burn_in_inline`` and
    ``train_step_inline``, for use inside an outer jit); ``step``, ``encode`` and ``attention_map``
    are plain functions (the caller jits them, e.g. the world model's imagination loop):

    * ``init(key, codebook=None) -> params`` and ``init_train_state(key, codebook=None) -> ActorCriticState``
    * ``initial_memory(B) -> (B, D)`` zeros
    * ``step(params, mem, tokens (B, K), key, train, return_attention=False) -> (logits, value, new_mem[, attn])``
    * ``unroll(params, mem, tokens (B, T, K), key, train, mask=None) -> (logits, values, mems, last_mem)``
    * ``burn_in(params, tokens (B, C, K), mask=None, mem=None) -> mem``
    * ``policy_fn(params, temperature, *, train=False, epsilon=0.0) -> fn(carry, tokens, key)``
    * ``actor_critic_loss(params, rollout, key) -> (loss, metrics)``
    * ``train_step(state, rollout, key) -> (state, metrics)`` (Adam after global-norm clipping)
    * ``attention_map(params, mem, tokens) -> ((K+2, K+2), mem_share)``; ``encode(...) -> (B, K+2, D)``

    ``train`` and ``return_attention`` are static (Python bools).
    """

    def __init__(self, config: PolicyConfig):
        if not isinstance(config, PolicyConfig):
            raise TypeError(f"DartPolicy: config must be a PolicyConfig, got {type(config).__name__}")
        self.config = config
        self.net = PolicyNet(config)
        self.optimizer = optax.chain(optax.clip_by_global_norm(config.grad_clip), optax.adam(config.learning_rate))
        # jit-compiled entry points (cached per instance; also callable inside an outer jit).
        self.unroll = jax.jit(self.unroll_inline, static_argnames=("train",))
        self.burn_in = jax.jit(self.burn_in_inline)
        self.actor_critic_loss = jax.jit(self._actor_critic_loss)
        self.train_step = jax.jit(self.train_step_inline)

    # ---------------------------------------------------------------- parameters and memory

    def init(self, key: jax.Array, codebook: Optional[jax.Array] = None):
        """Flax variables ``{'params': ...}``. With ``token_embedding='codebook'``, ``codebook`` (N, d) is
        required and stored (see :meth:`set_codebook`); with 'learned' it must be None."""
        c = self.config
        tokens = jnp.zeros((1, c.tokens_per_obs), jnp.int32)
        params = self.net.init(key, tokens, self.initial_memory(1))
        if c.token_embedding == "codebook":
            if codebook is None:
                raise ValueError("DartPolicy.init: token_embedding='codebook' needs the tokenizer codebook "
                                 f"(shape ({c.vocab_size}, {c.codebook_dim})), got None")
            params = self.set_codebook(params, codebook)
        elif codebook is not None:
            raise ValueError("DartPolicy.init: a codebook was given but token_embedding='learned' (use "
                             "token_embedding='codebook' to embed with it)")
        return params

    def set_codebook(self, params, codebook: jax.Array):
        """Copy of ``params`` with the tokenizer codebook (N, d) replaced (token_embedding='codebook' only)."""
        c = self.config
        if c.token_embedding != "codebook":
            raise ValueError(f"DartPolicy.set_codebook: needs token_embedding='codebook', got {c.token_embedding!r}")
        codebook = jnp.asarray(codebook, jnp.float32)
        if codebook.shape != (c.vocab_size, c.codebook_dim):
            raise ValueError(f"DartPolicy.set_codebook: codebook must have shape ({c.vocab_size}, {c.codebook_dim}) "
                             f"(vocab_size, codebook_dim), got shape {tuple(codebook.shape)}")
        inner = dict(params["params"])
        inner["codebook"] = codebook
        return {**params, "params": inner}

    def initial_memory(self, batch_size: int) -> jax.Array:
        """MEM_{-1}: zeros (B, D) float32."""
        return jnp.zeros((batch_size, self.config.embed_dim), jnp.float32)

    # ---------------------------------------------------------------- one step / sequences

    def _check_tokens(self, where: str, tokens, ndim: int, shape_doc: str):
        k = self.config.tokens_per_obs
        if tokens.ndim != ndim or tokens.shape[-1] != k:
            raise ValueError(f"DartPolicy.{where}: tokens must have shape {shape_doc} with K={k}, got shape "
                             f"{tuple(tokens.shape)}")
        if not jnp.issubdtype(tokens.dtype, jnp.integer):
            raise ValueError(f"DartPolicy.{where}: tokens must be integer token indices, got dtype {tokens.dtype}")

    def _check_mem(self, where: str, mem, batch: int):
        expected = (batch, self.config.embed_dim)
        if tuple(mem.shape) != expected:
            raise ValueError(f"DartPolicy.{where}: mem must have shape {expected} (batch, embed_dim), got shape "
                             f"{tuple(mem.shape)}")

    def _token_mask(self, key, batch: int, train: bool):
        c = self.config
        n = c.num_masked_tokens
        if n == 0 or not (train or c.obs_mask_at_test):
            return None
        if key is None:
            raise ValueError("DartPolicy.step: obs_mask_ratio > 0 needs a key to draw the masked tokens, got None")
        rank = jnp.argsort(jnp.argsort(jax.random.uniform(key, (batch, c.tokens_per_obs)), axis=-1), axis=-1)
        return rank >= n

    def step(self, params, mem, tokens, key, train: bool, return_attention: bool = False):
        """One policy step (Eq. 3.2-3.3): tokens (B, K) int, mem = MEM_{t-1} (B, D) ->
        ``(logits (B, A), value (B,), new_mem = h_t (B, D))``, plus attn (L, B, H, K+2, K+2) when
        ``return_attention``. ``train`` (static) turns on dropout and observation masking; ``key`` may be None
        when neither applies."""
        self._check_tokens("step", tokens, 2, "(B, K)")
        self._check_mem("step", mem, tokens.shape[0])
        if key is None:
            k_mask = k_drop = None
        else:
            k_mask, k_drop = jax.random.split(key)
        token_mask = self._token_mask(k_mask, tokens.shape[0], train)
        rngs = None
        if train and self.config.dropout > 0:
            if k_drop is None:
                raise ValueError("DartPolicy.step: train=True with dropout > 0 needs a key, got None")
            rngs = {"dropout": k_drop}
        logits, value, h, _, attn = self.net.apply(params, tokens, mem, token_mask, deterministic=not train,
                                                   return_attention=return_attention, rngs=rngs)
        if return_attention:
            return logits, value, h, attn
        return logits, value, h

    def encode(self, params, mem, tokens, key=None, train: bool = False):
        """Encoder outputs for every position, (B, K+2, D) in the order [CLS, z^1..z^K, MEM] (for analysis)."""
        self._check_tokens("encode", tokens, 2, "(B, K)")
        self._check_mem("encode", mem, tokens.shape[0])
        k_mask, k_drop = (None, None) if key is None else jax.random.split(key)
        token_mask = self._token_mask(k_mask, tokens.shape[0], train)
        rngs = {"dropout": k_drop} if train and self.config.dropout > 0 else None
        return self.net.apply(params, tokens, mem, token_mask, deterministic=not train, rngs=rngs)[3]

    def unroll_inline(self, params, mem, tokens, key, train: bool, mask=None):
        """Run the policy over a sequence with ``lax.scan``, carrying MEM (differentiable through the chain).

        The body of :attr:`unroll` without its jit, for use inside an outer jit.

        tokens (B, T, K) int, mem (B, D); mask (B, T) bool or None: where False the step is skipped as a
        non-frame (the memory entering the next step is reset to :meth:`initial_memory`; its outputs are
        still computed). Returns ``(logits (B, T, A), values (B, T), mems (B, T, D), last_mem (B, D))`` with
        ``mems[:, t] = MEM_t`` (the memory after step t, before any reset).
        """
        self._check_tokens("unroll", tokens, 3, "(B, T, K)")
        b, t, _ = tokens.shape
        self._check_mem("unroll", mem, b)
        if mask is not None and tuple(mask.shape) != (b, t):
            raise ValueError(f"DartPolicy.unroll: mask must have shape {(b, t)} (batch, time), got shape "
                             f"{tuple(mask.shape)}")
        keys = jax.random.split(key, t) if key is not None else None
        valid = jnp.ones((t, b), bool) if mask is None else jnp.swapaxes(jnp.asarray(mask, bool), 0, 1)
        zero = self.initial_memory(b)

        def body(m, inp):
            tok, k, ok = inp
            logits, value, h = self.step(params, m, tok, k, train)
            next_m = jnp.where(ok[:, None], h, zero)
            return next_m, (logits, value, h)

        xs = (jnp.swapaxes(tokens, 0, 1), keys, valid)  # keys None: an empty pytree, body gets None
        last, (logits, values, mems) = jax.lax.scan(body, mem.astype(jnp.float32), xs)
        return jnp.swapaxes(logits, 0, 1), jnp.swapaxes(values, 0, 1), jnp.swapaxes(mems, 0, 1), last

    def burn_in_inline(self, params, tokens, mask=None, mem=None):
        """The body of :attr:`burn_in` without its jit, for use inside an outer jit: MEM after running the policy (train=False) over real context frames tokens (B, C, K), from
        ``mem`` (default :meth:`initial_memory`). ``mask`` (B, C) bool marks real frames (False: padding or a
        frame before an episode start; the memory restarts from zeros after it). C = 0 returns ``mem``."""
        self._check_tokens("burn_in", tokens, 3, "(B, C, K)")
        b = tokens.shape[0]
        mem = self.initial_memory(b) if mem is None else mem
        if tokens.shape[1] == 0:
            return mem
        return self.unroll_inline(params, mem, tokens, None, False, mask=mask)[3]

    # ---------------------------------------------------------------- acting

    def policy_fn(self, params, temperature: float, *, train: bool = False, epsilon: float = 0.0
                  ) -> Callable[[jax.Array, jax.Array, jax.Array], tuple]:
        """``fn(carry, tokens, key) -> (action, carry, extras)`` for the world model's ``imagine``.

        carry = MEM (B, D) float32 (start from :meth:`initial_memory` or :meth:`burn_in`); tokens (B, K) int;
        action (B,) int32 ~ softmax(logits / temperature), replaced by a uniform action with probability
        ``epsilon``; extras = {'logits' (B, A) untempered, 'value' (B,), 'entropy' (B,) of the tempered
        distribution, 'log_prob' (B,) of the action under it}.
        """
        if not temperature > 0:
            raise ValueError(f"DartPolicy.policy_fn: temperature must be > 0, got {temperature!r}")
        num_actions = self.config.num_actions

        def fn(carry, tokens, key):
            k_step, k_act, k_eps, k_uni = jax.random.split(key, 4)
            logits, value, new_mem = self.step(params, carry, tokens, k_step, train)
            dist = rl.Categorical(logits / temperature)
            action = dist.sample(k_act)
            if epsilon > 0:
                explore = jax.random.uniform(k_eps, action.shape) < epsilon
                action = jnp.where(explore, jax.random.randint(k_uni, action.shape, 0, num_actions), action)
            extras = {"logits": logits, "value": value, "entropy": dist.entropy(), "log_prob": dist.log_prob(action)}
            return action, new_mem, extras

        return fn

    # ---------------------------------------------------------------- actor-critic

    def _actor_critic_loss(self, params, rollout: ImaginedRollout, key: jax.Array):
        """IRIS / DreamerV2 actor-critic loss on imagined trajectories (module docstring) -> (loss, metrics)."""
        c = self.config
        tokens = jnp.asarray(rollout.tokens)
        self._check_tokens("actor_critic_loss", tokens, 3, "(B, H+1, K)")
        b, t1, _ = tokens.shape
        h = t1 - 1
        if h < 1:
            raise ValueError(f"DartPolicy.actor_critic_loss: rollout.tokens needs H+1 >= 2 steps, got {t1}")
        for name in ("actions", "rewards", "dones"):
            got = tuple(jnp.shape(getattr(rollout, name)))
            if got != (b, h):
                raise ValueError(f"DartPolicy.actor_critic_loss: rollout.{name} must have shape {(b, h)} (B, H) "
                                 f"for tokens of shape {tuple(tokens.shape)}, got shape {got}")
        mem0 = jax.lax.stop_gradient(jnp.asarray(rollout.mem, jnp.float32))
        self._check_mem("actor_critic_loss", mem0, b)

        logits, values, _, _ = self.unroll_inline(params, mem0, tokens, key, True)
        logits = logits[:, :h] / c.temperature_train
        rewards = jnp.asarray(rollout.rewards, jnp.float32)
        dones = jnp.asarray(rollout.dones).astype(jnp.float32)
        # Time-major λ-returns, no bootstrap past a predicted end (termination = done in imagination).
        returns = rl.lambda_returns(rewards.T, jax.lax.stop_gradient(values[:, 1:]).T, dones.T, dones.T,
                                    gamma=c.gamma, lam=c.lam).T
        returns = jax.lax.stop_gradient(returns)
        # Step t counts while no end was predicted before it (imagination "stops on episode-end").
        weight = jnp.cumprod(jnp.concatenate([jnp.ones((b, 1)), 1.0 - dones[:, :-1]], axis=1), axis=1)
        total = jnp.maximum(jnp.sum(weight), 1.0)

        def mean(x):
            return jnp.sum(weight * x) / total

        v = values[:, :h]
        dist = rl.Categorical(logits)
        log_prob = dist.log_prob(jnp.asarray(rollout.actions).astype(jnp.int32))
        entropy = dist.entropy()
        advantage = jax.lax.stop_gradient(returns - v)
        critic_loss = mean(jnp.square(v - returns))
        policy_loss = -mean(log_prob * advantage)
        entropy_loss = -c.entropy_weight * mean(entropy)
        loss = policy_loss + entropy_loss + critic_loss
        metrics = {
            "loss": loss, "policy_loss": policy_loss, "critic_loss": critic_loss, "entropy": mean(entropy),
            "value": mean(v), "lambda_return": mean(returns), "advantage": mean(advantage),
            "reward": mean(rewards), "valid_fraction": jnp.mean(weight),
        }
        return loss, metrics

    def init_train_state(self, key: jax.Array, codebook: Optional[jax.Array] = None) -> ActorCriticState:
        """Fresh params (:meth:`init`) with an empty Adam state."""
        params = self.init(key, codebook)
        return ActorCriticState(params=params, opt_state=self.optimizer.init(params), step=jnp.zeros((), jnp.int32))

    def train_step_inline(self, state: ActorCriticState, rollout: ImaginedRollout, key: jax.Array):
        """One Adam step (after global-norm clipping) on the actor-critic loss of an imagined ``rollout`` ->
        ``(state, metrics)`` with ``grad_norm`` added; the body of :attr:`train_step` without its jit, for use
        inside an outer jit."""
        with jax.named_scope("ac_loss"):  # scopes only label ops (benchmarks/profile_trace.py)
            (_, metrics), grads = jax.value_and_grad(self._actor_critic_loss, has_aux=True)(state.params, rollout, key)
        with jax.named_scope("ac_optimizer"):
            updates, opt_state = self.optimizer.update(grads, state.opt_state, state.params)
            params = optax.apply_updates(state.params, updates)
        metrics = dict(metrics, grad_norm=optax.tree.norm(grads))
        return ActorCriticState(params=params, opt_state=opt_state, step=state.step + 1), metrics

    # ---------------------------------------------------------------- analysis

    def attention_map(self, params, mem, tokens):
        """Fig. 3.3 heat map: attention averaged over layers, heads and the batch, (K+2, K+2) over
        [CLS, z^1..z^K, MEM] (train=False), and the MEM token's share, ``map[0, -1]``: the average weight
        the CLS token gives MEM. Pass e.g. 20 states of an episode as the batch (as the thesis does)."""
        _, _, _, attn = self.step(params, mem, tokens, None, False, return_attention=True)
        avg = jnp.mean(average_attention(attn), axis=0)
        return avg, avg[0, -1]
