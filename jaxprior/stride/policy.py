"""STRIDE's composer policy over a growing skill codebook (thesis ch. 4: Fig. 4.2, Alg. 4.1, §4.4, Eq. 4.2-4.9).

One :class:`StridePolicy` is the policy network of one PPO run that learns behaviour ``k`` (1-based,
a static Python int; a new PPO run per behaviour, §4.4.2). For behaviour ``k`` and an observation
``o_t = [s_{t-n:t}, g_t]`` it computes (Alg. 4.1)::

    h_t, z_state = GRU-MLP_state^(k)(s_{t-n:t})             line 1   (h_t in R^gru_width)
    z_task       = MLP_task^(k)(g_t)                          line 2
    w            = softmax(MLP_composer^(k)([z_state, z_task]))  lines 3-5, slots > k masked to -inf
    query  union:     e* = argmax_{e in C_1 ∪ .. ∪ C_k} cos(z_task, e)          line 6 (Eq. 4.2)
           per_slice: e_j = argmax_{e in C_j} cos(z_task, e),  j = 1..k       Eq. 4.6
    (mu_j, log sigma_j) = D_j(e, h_t)   for j = 1..k (D_j frozen for j < k)   lines 7-9
    mu = Σ_j w_j mu_j                                        line 10, Eq. 4.7-4.8
    sigma = sigma_k                                          line 11, Eq. 4.8
    a_t ~ N(mu, diag(sigma^2))                               line 12, Eq. 4.5

with the commitment loss ``β Σ_j ||ẑ_task - sg(ê_j)||²`` (Eq. 4.3, Eq. 4.9; ``^`` = L2-normalised, as for
the cosine book of Cao et al. 2023, see :func:`jaxprior.core.vq.quantize`) added to the PPO loss. With
``query='union'`` there is one selected code and the sum has the single term to ``e*``. Gradients reach
the task encoder through the straight-through estimator (§4.4.1.3); the codes themselves are moved only
by the EMA of §4.3.2 (:meth:`StridePolicy.post_update`, run by :mod:`jaxprior.core.ppo` after the SGD
epochs), and only the newest slice ``C_k`` moves: earlier slices are frozen (§4.4.2.3).

Parameter layout (fixed for every behaviour, so checkpoints and compiled shapes never change)
-----------------------------------------------------------------------------------------
``params = {"slots": {"slot_0": ..., ..., "slot_{B-1}": ...}, "codebook": {...}}`` with ``B =
max_behaviours``. Slot ``j`` (0-based; slot/slice ``j`` belongs to behaviour ``j + 1``) holds the flax
variables of ``state`` (GRU + MLP), ``task`` (MLP), ``proj`` (only when ``task_latent != codeword_dim``),
``composer``, ``decoder`` (D_{j+1}) and ``critic``. Behaviour ``k`` uses slot ``k-1``'s encoders, composer
and critic and the decoders of slots ``0..k-1``. The codebook is a cosine :class:`jaxprior.core.vq.Codebook`
with capacity ``codes_per_behaviour * max_behaviours``; slice ``j`` holds behaviour ``j+1``'s codes.

PPO differentiates every leaf of ``params`` (``jax.grad`` refuses integer and bool leaves), so the
codebook's int/bool fields are stored as float32 (:func:`codebook_to_params`) and rebuilt into a
``vq.Codebook`` inside every call (:func:`codebook_from_params`; static fields come from the config).
Float32 holds integers exactly up to 2^24, which bounds the per-code cumulative ``usage`` counter that
stays exact (about 1.7e7 selections of one code). :meth:`StridePolicy.trainable_mask` marks the whole
codebook untrainable, so PPO leaves it bit-identical; only :meth:`StridePolicy.post_update` writes it.
(PPO's ``param_max_abs`` metric therefore also sees the ``usage`` counter, which grows with training;
it still turns non-finite on a NaN anywhere, which is what the trainer's guard needs.)

Deviations from the thesis (each is a choice the thesis leaves open or one we had to make)
---------------------------------------------------------------------------------------
* **Markov state encoder.** Alg. 4.1 carries the GRU state ``h_{t-1}`` across env steps. Here the GRU runs
  over the window ``s_{t-n:t}`` from ``h = 0`` at every step, so the policy is a function of the
  observation alone and PPO stores no recurrent state (the window already carries the recent history
  Eq. 4.4 asks for). ``h_t`` is the GRU's state after the newest frame.
* **Decoder state input.** Alg. 4.1 line 8 feeds ``h_t`` to ``D_j``; §4.4.1.2 concatenates ``z_q`` with
  ``z_state``. ``decoder_state='hidden'`` (default) follows Alg. 4.1, ``'z_state'`` follows §4.4.1.2.
* **Projection.** Fig. 4.2 says the task latent "is projected into the codebook space"; a bias-free linear
  map is used when ``task_latent != codeword_dim`` (with the thesis' 128 = 128 there is none).
* **Critic.** The thesis does not describe the critic; each slot has an MLP critic on the raw observation
  (``critic_input='obs'``, separate from the actor as Andrychowicz et al. 2021 recommend) or on
  ``[z_state, z_task]`` (``'latent'``).
* **Standard deviation.** Eq. 4.8 writes ``σ² = σ̄_k²``; we read it with Alg. 4.1 line 11 as the newest
  decoder's ``σ_k``. ``σ = exp(log σ) + min_std`` (``std_param='exp'``, Alg. 4.1's "log ... ensures σ > 0")
  or ``softplus(.) + min_std``; the output bias starts at ``init_std``. ``ClippedGaussian`` (default, the
  plain Gaussian of Eq. 4.5 with the env clipping the action) or ``TanhGaussian``.
* **Not in the thesis, our picks:** hidden widths, activation (ELU), β = 0.25 (van den Oord et al. 2017),
  EMA decay 0.99, the optional dead-code restart of the newest slice (off by default).
* **Standalone behaviours.** ``StridePolicy(config, k).init`` allocates ``k`` random slices (the first
  ``k-1`` frozen), so any behaviour can be instantiated on its own; a curriculum instead calls
  :meth:`StridePolicy.grow` on the trained params of behaviour ``k``.
* **Growth warm start.** The thesis adds a fresh encoder and composer per behaviour (§4.4.2). With
  ``grow_copy=True`` (default) :meth:`StridePolicy.grow` copies slot ``k-1``'s state/task encoders
  (+ projection), composer and critic into slot ``k``, so the frozen decoders keep receiving the inputs
  they were trained on; the new decoder ``D_{k+1}`` always starts fresh. ``grow_copy=False`` is the
  thesis-literal fresh start. New codes are initialised from task latents of observations passed to
  ``grow`` (``grow_init='latent'``, as in k-means seeding / Jukebox code restarts) or randomly on the
  unit sphere (``'random'``, or when no observations are given).
* **EMA assignments.** ``union``: a newest-slice code moves with the samples whose ``e*`` it is (samples
  that picked a frozen code leave the newest slice alone). ``per_slice``: with the samples whose nearest
  newest-slice code it is. The EMA rule itself is :func:`jaxprior.core.vq.ema_update` (which names its own
  deviation from the printed §4.3.2 update).

Observation layout: ``obs = [X_{t-n}, ..., X_t, g_t]`` flattened, oldest frame first, so
``observation_size = window_frames * frame_size + goal_size``. Observations reach the network already
normalised by PPO's running statistics; pass normalised observations to :meth:`StridePolicy.policy_trace`
and :meth:`StridePolicy.grow` too.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Literal, Optional, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxprior.core import config as cfglib
from jaxprior.core.config import field
from jaxprior.core import rl, vq
from jaxprior.core.networks import MLP, PolicyOutput

__all__ = [
    "StrideConfig",
    "StrideForward",
    "StridePolicy",
    "codebook_from_params",
    "codebook_to_params",
    "set_code_enabled",
]

_CODEBOOK_FLOAT_FIELDS = ("codes", "ema_count", "ema_sum")
_CODEBOOK_INT_FIELDS = ("slice_id", "usage", "num_slices")
_CODEBOOK_BOOL_FIELDS = ("active", "frozen", "enabled")
_COPIED_ON_GROW = ("state", "task", "proj", "composer", "critic")


# ----------------------------------------------------------------------------------------------------
# Config
# ----------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class StrideConfig:
    """Sizes and options of :class:`StridePolicy` (defaults: CPU-sized; Alg. 4.1 sizes: :func:`experiments.stride.paper_stride_config`)."""

    frame_size: int = field(doc="d_x: size of one proprioceptive frame X_t (Eq. 4.4).", low=1)
    goal_size: int = field(doc="d_g: size of the task goal g_t (Alg. 4.1 input).", low=1)
    action_size: int = field(doc="d_a: action dimension.", low=1)
    window_frames: int = field(
        4, doc="n + 1: frames X_{t-n..t} in the state window (Eq. 4.4; n not given in the thesis).", low=1
    )
    gru_width: int = field(64, doc="GRU state size h (thesis: 256, Alg. 4.1).", low=1)
    state_hidden: tuple[int, ...] = field((64,), doc="Hidden widths of the MLP after the GRU (GRU-MLP_state).", low=1)
    state_latent: int = field(32, doc="Size of z_state (thesis: 128, Alg. 4.1 line 1).", low=1)
    task_hidden: tuple[int, ...] = field((64,), doc="Hidden widths of MLP_task.", low=1)
    task_latent: int = field(32, doc="Size of z_task (thesis: 128, Alg. 4.1 line 2).", low=1)
    codeword_dim: int = field(32, doc="Codeword dimension d_c (thesis: 128, Table 4.1).", low=1)
    codes_per_behaviour: int = field(16, doc="Codewords per behaviour slice (16, §4.6.2).", low=1)
    max_behaviours: int = field(8, doc="Preallocated behaviour slots / codebook slices (8 behaviours, §4.5.1).", low=1)
    composer_hidden: tuple[int, ...] = field((64,), doc="Hidden widths of the lightweight composer MLP (§4.4.2.2).", low=1)
    decoder_hidden: tuple[int, ...] = field((64, 64), doc="Hidden widths of every decoder D_j.", low=1)
    decoder_state: Literal["hidden", "z_state"] = field(
        "hidden", doc="State input of D_j: GRU state h_t (Alg. 4.1 line 8) or z_state (§4.4.1.2)."
    )
    critic_hidden: tuple[int, ...] = field((64, 64), doc="Hidden widths of the critic MLP (not in the thesis).", low=1)
    critic_input: Literal["obs", "latent"] = field(
        "obs", doc="Critic input: the raw observation (separate critic) or [z_state, z_task] (shared encoders)."
    )
    activation: Literal["tanh", "relu", "swish", "elu"] = field("elu", doc="Hidden activation of every MLP.")
    query: Literal["union", "per_slice"] = field(
        "union",
        doc="Codebook query: one argmax over C_1..C_k fed to all decoders (Alg. 4.1 line 6) or slice j's "
        "nearest code fed to D_j (Eq. 4.6).",
    )
    ema_decay: float = field(
        0.99, doc="EMA decay λ of the codebook update (§4.3.2; value not given in the thesis).", low=0.0, high=0.9999
    )
    ema_eps: float = field(1e-5, doc="Laplace smoothing of the EMA cluster sizes.", low=1e-12)
    commitment_weight: float = field(
        0.25, doc="β: weight of the summed commitment loss (Eq. 4.9) in the PPO loss.", low=0.0
    )
    distribution: Literal["clipped_gaussian", "tanh_gaussian"] = field(
        "clipped_gaussian", doc="Action distribution over N(mu, sigma^2) (Eq. 4.5): env-clipped or tanh-squashed."
    )
    std_param: Literal["exp", "softplus"] = field(
        "exp", doc="sigma = exp(raw) + min_std (log-std, Alg. 4.1) or softplus(raw) + min_std."
    )
    init_std: float = field(0.5, doc="Action std of a fresh decoder (output bias; not in the thesis).", low=1e-6)
    min_std: float = field(1e-3, doc="Lower bound added to every std.", low=0.0)
    grow_init: Literal["latent", "random"] = field(
        "latent", doc="New slice codes: task latents of observations given to grow(), or random on the sphere."
    )
    grow_copy: bool = field(
        True, doc="grow() copies slot k's encoders, composer and critic into slot k+1 (False: fresh, thesis-literal)."
    )
    dead_code_threshold: Optional[float] = field(
        None, doc="Restart newest-slice codes whose EMA count falls below this (Jukebox practice; none = off).", low=0.0
    )

    def __post_init__(self):
        cfglib.validate(self)
        if not self.init_std > self.min_std:
            raise cfglib.ConfigError(
                f"StrideConfig: init_std={self.init_std} must be greater than min_std={self.min_std}"
            )

    @property
    def observation_size(self) -> int:
        """``window_frames * frame_size + goal_size``: the flat ``[window, goal]`` observation."""
        return self.window_frames * self.frame_size + self.goal_size

    @property
    def window_size(self) -> int:
        """``window_frames * frame_size``: the length of the flattened window part of ``obs``."""
        return self.window_frames * self.frame_size

    @property
    def capacity(self) -> int:
        """Codebook rows preallocated: ``codes_per_behaviour * max_behaviours``."""
        return self.codes_per_behaviour * self.max_behaviours


# ----------------------------------------------------------------------------------------------------
# Codebook <-> float params
# ----------------------------------------------------------------------------------------------------


def codebook_to_params(cb: vq.Codebook) -> dict:
    """The codebook's array fields as a dict of float32 arrays (ints/bools cast; see module docstring)."""
    out = {}
    for name in _CODEBOOK_FLOAT_FIELDS + _CODEBOOK_INT_FIELDS + _CODEBOOK_BOOL_FIELDS:
        out[name] = jnp.asarray(getattr(cb, name)).astype(jnp.float32)
    return out


def codebook_from_params(p: dict, config: StrideConfig) -> vq.Codebook:
    """Rebuild the cosine ``vq.Codebook`` from :func:`codebook_to_params`' dict and the config's statics."""
    expected = set(_CODEBOOK_FLOAT_FIELDS + _CODEBOOK_INT_FIELDS + _CODEBOOK_BOOL_FIELDS)
    if not isinstance(p, dict) or set(p) != expected:
        got = sorted(p) if isinstance(p, dict) else type(p).__name__
        raise ValueError(f"codebook_from_params: expected params['codebook'] with keys {sorted(expected)}, got {got}")
    c, d = config.capacity, config.codeword_dim
    if tuple(p["codes"].shape) != (c, d):
        raise ValueError(
            f"codebook_from_params: params['codebook']['codes'] must have shape ({c}, {d}) "
            f"(codes_per_behaviour * max_behaviours, codeword_dim), got {tuple(p['codes'].shape)}"
        )
    fields = {name: jnp.asarray(p[name], jnp.float32) for name in _CODEBOOK_FLOAT_FIELDS}
    for name in _CODEBOOK_INT_FIELDS:
        fields[name] = jnp.round(p[name]).astype(jnp.int32)
    for name in _CODEBOOK_BOOL_FIELDS:
        fields[name] = p[name] > 0.5
    return vq.Codebook(
        **fields,
        metric="cosine",
        decay=float(config.ema_decay),
        eps=float(config.ema_eps),
        max_slices=config.max_behaviours,
        init_scale=1.0,
    )


def set_code_enabled(params: dict, config: StrideConfig, index, enabled) -> dict:
    """Codeword surgery (§4.6.3): enable/disable codes by global row index; a disabled code is never
    selected by any behaviour (:func:`jaxprior.core.vq.set_enabled`). Returns new params."""
    cb = vq.set_enabled(codebook_from_params(params["codebook"], config), index, enabled)
    return {**params, "codebook": codebook_to_params(cb)}


def _concrete(x: Any) -> Optional[np.ndarray]:
    """``x`` as NumPy when its value is known now, ``None`` inside a trace."""
    try:
        return np.asarray(x)
    except jax.errors.JAXTypeError:
        return None


# ----------------------------------------------------------------------------------------------------
# Modules
# ----------------------------------------------------------------------------------------------------


def _orthogonal_blocks(blocks: int):
    """Init of an (H, blocks * H) kernel as ``blocks`` independent orthogonal H x H matrices side by side."""
    base = nn.initializers.orthogonal()

    def init(key, shape, dtype=jnp.float32):
        h = shape[0]
        return jnp.concatenate([base(k, (h, h), dtype) for k in jax.random.split(key, blocks)], axis=1)

    return init


class FusedGRU(nn.Module):
    """A GRU over a short sequence from h = 0 (Cho et al. 2014, the gate form of ``flax.linen.GRUCell``)::

        r = σ(W_ir x + b_ir + W_hr h)      z = σ(W_iz x + b_iz + W_hz h)
        n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))      h' = (1 - z) ⊙ n + z ⊙ h

    with the three input maps of all time steps in one matrix product (they do not depend on h) and the
    three recurrent maps of a step in another, the loop unrolled: the same function and initial
    distribution as ``nn.RNN(nn.GRUCell(H))`` (LeCun-normal input kernels, orthogonal recurrent blocks,
    zero biases) in 1 + T matrix products instead of 6 T, which matters on a GPU where this small
    network runs once per PPO minibatch step. Parameters: ``input_kernel (d, 3H)``, ``input_bias (3H)``,
    ``hidden_kernel (H, 3H)``, ``hidden_bias (H)`` (b_hn), gate order r, z, n.
    Input ``(..., T, d)``; returns the state after the last step, ``(..., H)``.
    """

    width: int

    @nn.compact
    def __call__(self, xs: jax.Array) -> jax.Array:
        hw = self.width
        wi = self.param("input_kernel", nn.initializers.lecun_normal(), (xs.shape[-1], 3 * hw), jnp.float32)
        bi = self.param("input_bias", nn.initializers.zeros_init(), (3 * hw,), jnp.float32)
        wh = self.param("hidden_kernel", _orthogonal_blocks(3), (hw, 3 * hw), jnp.float32)
        bh = self.param("hidden_bias", nn.initializers.zeros_init(), (hw,), jnp.float32)
        xi = xs @ wi + bi  # (..., T, 3H)
        h = jnp.zeros(xs.shape[:-2] + (hw,), xi.dtype)
        for t in range(xs.shape[-2]):
            hh = h @ wh
            r = jax.nn.sigmoid(xi[..., t, :hw] + hh[..., :hw])
            z = jax.nn.sigmoid(xi[..., t, hw : 2 * hw] + hh[..., hw : 2 * hw])
            n = jnp.tanh(xi[..., t, 2 * hw :] + r * (hh[..., 2 * hw :] + bh))
            h = (1.0 - z) * n + z * h
        return h


class _StateEncoder(nn.Module):
    """GRU-MLP_state (Alg. 4.1 line 1): a GRU over the window from h = 0, then an MLP to z_state."""

    gru_width: int
    hidden: Sequence[int]
    latent: int
    activation: str

    @nn.compact
    def __call__(self, window: jax.Array) -> tuple[jax.Array, jax.Array]:
        h = FusedGRU(self.gru_width, name="gru")(window)
        z = MLP(tuple(self.hidden), self.latent, self.activation, name="mlp")(h)
        return h, z


@struct.dataclass
class StrideForward:
    """Every intermediate of one forward pass for ``N`` flattened observations (behaviour ``k``).

    Attributes:
      h: ``(N, gru_width)`` GRU state after the newest frame.
      z_state: ``(N, state_latent)``.
      z_task: ``(N, task_latent)`` (continuous, before quantisation; the composer's input).
      z_code: ``(N, codeword_dim)`` task latent in codebook space (after the optional projection).
      logits: ``(N, max_behaviours)`` composer logits, ``-inf`` for slots ``>= k``.
      weights: ``(N, max_behaviours)`` softmax weights w (zero for slots ``>= k``).
      code: ``(N,)`` int32: ``e*`` (union) or the newest slice's nearest code (per_slice).
      slice_codes: ``(N, max_behaviours)`` int32 nearest selectable code of every slice ``< k``, ``-1``
        elsewhere (Eq. 4.6). With ``query='union'`` it is only computed for :meth:`StridePolicy.forward`
        and :meth:`StridePolicy.policy_trace` (all ``-1`` inside ``apply``, where it is not needed).
      decoder_inputs: ``(k, N, codeword_dim)`` straight-through codeword fed to ``D_j``.
      decoder_state: ``(N, ds)`` the state part of every decoder's input (h_t or z_state).
      means: ``(k, N, action_size)`` per-decoder means μ_j.
      raw_std: ``(k, N, action_size)`` per-decoder raw std outputs (log σ_j for ``std_param='exp'``).
      loc: ``(N, action_size)`` mixture mean Σ_j w_j μ_j (Eq. 4.7-4.8).
      scale: ``(N, action_size)`` σ_k (Eq. 4.8, Alg. 4.1 line 11).
      commitment: scalar Σ_j commitment_j (Eq. 4.9; one term for union).
    """

    h: jax.Array
    z_state: jax.Array
    z_task: jax.Array
    z_code: jax.Array
    logits: jax.Array
    weights: jax.Array
    code: jax.Array
    slice_codes: jax.Array
    decoder_inputs: jax.Array
    decoder_state: jax.Array
    means: jax.Array
    raw_std: jax.Array
    loc: jax.Array
    scale: jax.Array
    commitment: jax.Array


# ----------------------------------------------------------------------------------------------------
# Policy
# ----------------------------------------------------------------------------------------------------


class StridePolicy:
    """Policy network of behaviour ``k`` for :func:`jaxprior.core.ppo.make_train` (see module docstring).

    Implements the policy-network protocol of :mod:`jaxprior.core.networks`: ``init``, ``apply``, ``value``,
    ``trainable_mask`` and ``post_update``; plus :meth:`grow` (prepare behaviour ``k + 1``),
    :meth:`policy_trace` (per-step skill trace) and :meth:`forward` (all intermediates).
    """

    def __init__(self, config: StrideConfig, behaviour: int):
        if not isinstance(config, StrideConfig):
            raise TypeError(f"StridePolicy: config must be a StrideConfig, got {type(config).__name__}")
        if isinstance(behaviour, bool) or not isinstance(behaviour, (int, np.integer)):
            raise TypeError(f"StridePolicy: behaviour must be a Python int k >= 1 (static), got {behaviour!r}")
        behaviour = int(behaviour)
        if not 1 <= behaviour <= config.max_behaviours:
            raise ValueError(
                f"StridePolicy: behaviour must be in [1, max_behaviours={config.max_behaviours}], got {behaviour}"
            )
        c = config
        self.config = c
        self.behaviour = behaviour
        self.action_size = c.action_size
        self.state_encoder = _StateEncoder(c.gru_width, tuple(c.state_hidden), c.state_latent, c.activation)
        self.task_encoder = MLP(tuple(c.task_hidden), c.task_latent, c.activation)
        self.projection = nn.Dense(c.codeword_dim, use_bias=False) if c.task_latent != c.codeword_dim else None
        self.composer = MLP(tuple(c.composer_hidden), c.max_behaviours, c.activation, out_scale=0.01)
        self.decoder = MLP(tuple(c.decoder_hidden), 2 * c.action_size, c.activation, out_scale=0.01)
        self.critic = MLP(tuple(c.critic_hidden), 1, c.activation, out_scale=1.0)
        if c.std_param == "exp":
            self._raw_std0 = math.log(c.init_std - c.min_std)
        else:  # inverse softplus
            x = c.init_std - c.min_std
            self._raw_std0 = x + math.log(-math.expm1(-x))

    # Public methods check shapes in Python, then call module-level jitted cores that take the policy as
    # a static argument: policies with equal (config, behaviour) share one compiled program per input
    # shape, and inside a caller's jit (the PPO loop) the cores are simply inlined.
    def __eq__(self, other: object) -> bool:
        return isinstance(other, StridePolicy) and (self.config, self.behaviour) == (other.config, other.behaviour)

    def __hash__(self) -> int:
        return hash((StridePolicy, self.config, self.behaviour))

    def __repr__(self) -> str:
        return f"StridePolicy(behaviour={self.behaviour}, config={self.config!r})"

    # ------------------------------------------------------------------ helpers
    @property
    def observation_size(self) -> int:
        return self.config.observation_size

    @property
    def _decoder_state_size(self) -> int:
        c = self.config
        return c.gru_width if c.decoder_state == "hidden" else c.state_latent

    @property
    def _critic_input_size(self) -> int:
        c = self.config
        return c.observation_size if c.critic_input == "obs" else c.state_latent + c.task_latent

    def next_behaviour(self) -> "StridePolicy":
        """The policy of behaviour ``k + 1`` (same config), to be used with :meth:`grow`'s params."""
        return StridePolicy(self.config, self.behaviour + 1)

    def _check_obs(self, obs: jax.Array, fn: str) -> jax.Array:
        obs = jnp.asarray(obs)
        c = self.config
        if obs.ndim < 1 or obs.shape[-1] != c.observation_size:
            raise ValueError(
                f"StridePolicy.{fn}: obs must have last dim window_frames*frame_size + goal_size = "
                f"{c.window_frames}*{c.frame_size} + {c.goal_size} = {c.observation_size} "
                f"([s_(t-n..t) flattened, g_t]), got shape {tuple(obs.shape)}"
            )
        return obs

    def _check_params(self, params: Any, fn: str, values: bool = True) -> None:
        if not isinstance(params, dict) or set(params) != {"slots", "codebook"}:
            got = sorted(params) if isinstance(params, dict) else type(params).__name__
            raise ValueError(f"StridePolicy.{fn}: params must be a dict with keys ['codebook', 'slots'], got {got}")
        want = {f"slot_{j}" for j in range(self.config.max_behaviours)}
        if set(params["slots"]) != want:
            raise ValueError(
                f"StridePolicy.{fn}: params['slots'] must hold slot_0..slot_{self.config.max_behaviours - 1} "
                f"(max_behaviours={self.config.max_behaviours}), got {sorted(params['slots'])}"
            )
        n = _concrete(params["codebook"]["num_slices"]) if values else None
        if n is not None and int(round(float(n))) < self.behaviour:
            raise ValueError(
                f"StridePolicy.{fn}: behaviour {self.behaviour} needs {self.behaviour} codebook slices, the params "
                f"hold {int(round(float(n)))} (call grow on the params of behaviour {int(round(float(n)))})"
            )

    def _slot(self, params: dict, j: int) -> dict:
        return params["slots"][f"slot_{j}"]

    def _query_book(self, params: dict) -> vq.Codebook:
        """The codebook restricted to the slices of behaviours 1..k (C_{<=k}); disabled codes stay out."""
        cb = codebook_from_params(params["codebook"], self.config)
        return cb.replace(enabled=cb.enabled & (cb.slice_id < self.behaviour) & (cb.slice_id >= 0))

    def _task_code(self, slot: dict, goal: jax.Array) -> tuple[jax.Array, jax.Array]:
        z_task = self.task_encoder.apply(slot["task"], goal)
        z_code = self.projection.apply(slot["proj"], z_task) if self.projection is not None else z_task
        return z_task, z_code

    def _split_obs(self, flat_obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        c = self.config
        window = flat_obs[:, : c.window_size].reshape(flat_obs.shape[0], c.window_frames, c.frame_size)
        return window, flat_obs[:, c.window_size :]

    # ------------------------------------------------------------------ protocol
    def init(self, key: jax.Array, observation_size: int) -> dict:
        """Parameters of all ``max_behaviours`` slots and a codebook with slices ``0..k-1`` (``< k-1`` frozen)."""
        c = self.config
        if int(observation_size) != c.observation_size:
            raise ValueError(
                f"StridePolicy.init: observation_size must be window_frames*frame_size + goal_size = "
                f"{c.window_frames}*{c.frame_size} + {c.goal_size} = {c.observation_size} for this StrideConfig "
                f"([s_(t-n..t) flattened, g_t]), got {observation_size}"
            )
        return self._init_core(key)  # eager: XLA's per-op cache makes it cheaper than compiling init whole

    def _init_core(self, key: jax.Array) -> dict:
        c = self.config
        k_slots, k_book = jax.random.split(key)
        # One slot is traced once and mapped over the keys, so compile time does not grow with max_behaviours.
        # lax.map (a sequential loop), not vmap: vmap batches the orthogonal init's QR factorisations, and two
        # batched LAPACK calls that XLA's CPU runtime runs concurrently deadlocked its 2-thread pool (gdb:
        # jax::ParallelBatchMap waiting in sgeqrf), hanging `make train-stride`.
        stacked = jax.lax.map(self._init_slot, jax.random.split(k_slots, c.max_behaviours))
        slots = {f"slot_{j}": jax.tree.map(lambda x, j=j: x[j], stacked) for j in range(c.max_behaviours)}
        cb = vq.init(
            k_book, c.capacity, c.codeword_dim, metric="cosine", decay=c.ema_decay, eps=c.ema_eps,
            max_slices=c.max_behaviours,
        )
        for kj in jax.random.split(k_book, self.behaviour):
            cb = vq.grow(cb, kj, c.codes_per_behaviour)
        if self.behaviour > 1:
            cb = vq.freeze(cb, list(range(self.behaviour - 1)))
        return {"slots": slots, "codebook": codebook_to_params(cb)}

    def _init_slot(self, key: jax.Array) -> dict:
        c = self.config
        ks = jax.random.split(key, 6)
        slot = {
            "state": self.state_encoder.init(ks[0], jnp.zeros((1, c.window_frames, c.frame_size))),
            "task": self.task_encoder.init(ks[1], jnp.zeros((1, c.goal_size))),
        }
        if self.projection is not None:
            slot["proj"] = self.projection.init(ks[2], jnp.zeros((1, c.task_latent)))
        slot["composer"] = self.composer.init(ks[3], jnp.zeros((1, c.state_latent + c.task_latent)))
        dec = self.decoder.init(ks[4], jnp.zeros((1, c.codeword_dim + self._decoder_state_size)))
        out = dec["params"]["out"]
        bias = jnp.concatenate([jnp.zeros((c.action_size,)), jnp.full((c.action_size,), self._raw_std0)])
        slot["decoder"] = {"params": {**dec["params"], "out": {**out, "bias": bias.astype(out["bias"].dtype)}}}
        slot["critic"] = self.critic.init(ks[5], jnp.zeros((1, self._critic_input_size)))
        return slot

    def forward(self, params: dict, obs: jax.Array) -> StrideForward:
        """All intermediates of Alg. 4.1 for ``obs`` of shape ``(..., observation_size)`` (flattened to N)."""
        self._check_params(params, "forward")
        obs = self._check_obs(obs, "forward")
        return _forward_jit(self, params, obs.reshape(-1, obs.shape[-1]))

    def _forward(self, params: dict, flat_obs: jax.Array, slice_codes: bool = False) -> StrideForward:
        c, k = self.config, self.behaviour
        n = flat_obs.shape[0]
        slot = self._slot(params, k - 1)
        window, goal = self._split_obs(flat_obs)
        h, z_state = self.state_encoder.apply(slot["state"], window)
        z_task, z_code = self._task_code(slot, goal)

        logits = self.composer.apply(slot["composer"], jnp.concatenate([z_state, z_task], axis=-1))
        live = jnp.arange(c.max_behaviours) < k
        logits = jnp.where(live, logits, -jnp.inf)
        weights = jax.nn.softmax(logits, axis=-1)

        cb = self._query_book(params)
        if c.query == "union":
            q = vq.quantize(cb, z_code)  # Alg. 4.1 line 6: argmax over C_{<=k}
            dec_in = jnp.broadcast_to(q.z_q[None], (k, n, c.codeword_dim))
            commitment = q.commitment_loss
            code = q.indices
            if slice_codes:
                per_slice_codes = vq.nearest_per_slice(cb, z_code).indices
            else:  # not needed for the action: skip the (N, S, C) per-slice search on the hot path
                per_slice_codes = jnp.full((n, c.max_behaviours), -1, jnp.int32)
        else:
            near = vq.nearest_per_slice(cb, z_code)  # Eq. 4.6, slices >= k are invalid
            dec_in = jnp.moveaxis(near.vectors[:, :k], 1, 0)
            commitment = near.commitment_loss
            code = near.indices[:, k - 1]
            per_slice_codes = near.indices

        dec_state = h if c.decoder_state == "hidden" else z_state
        x = jnp.concatenate([dec_in, jnp.broadcast_to(dec_state[None], (k,) + dec_state.shape)], axis=-1)
        stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *[self._slot(params, j)["decoder"] for j in range(k)])
        out = jax.vmap(self.decoder.apply)(stacked, x)  # (k, N, 2A)
        means, raw_std = jnp.split(out, 2, axis=-1)
        loc = jnp.einsum("nk,kna->na", weights[:, :k], means)  # Eq. 4.7-4.8, Alg. 4.1 line 10
        scale = rl.gaussian_scale(raw_std[k - 1], kind=c.std_param, min_scale=c.min_std)  # line 11
        return StrideForward(
            h=h,
            z_state=z_state,
            z_task=z_task,
            z_code=z_code,
            logits=logits,
            weights=weights,
            code=code,
            slice_codes=per_slice_codes,
            decoder_inputs=dec_in,
            decoder_state=dec_state,
            means=means,
            raw_std=raw_std,
            loc=loc,
            scale=scale,
            commitment=commitment,
        )

    def _dist(self, loc: jax.Array, scale: jax.Array):
        if self.config.distribution == "tanh_gaussian":
            return rl.TanhGaussian(loc=loc, scale=scale)
        return rl.ClippedGaussian(loc=loc, scale=scale)

    def _flat_value(self, params: dict, flat_obs: jax.Array, forward: Optional[StrideForward]) -> jax.Array:
        """The newest slot's critic on observations flattened to ``(batch, observation_size)``; ``forward``, the
        policy's pass over the same batch when there is one, supplies the encoders' latents."""
        slot = self._slot(params, self.behaviour - 1)
        if self.config.critic_input == "obs":
            x = flat_obs
        else:
            if forward is None:
                window, goal = self._split_obs(flat_obs)
                _, z_state = self.state_encoder.apply(slot["state"], window)
                z_task = self.task_encoder.apply(slot["task"], goal)
            else:
                z_state, z_task = forward.z_state, forward.z_task
            x = jnp.concatenate([z_state, z_task], axis=-1)
        return self.critic.apply(slot["critic"], x)[..., 0]

    def apply(self, params: dict, obs: jax.Array) -> PolicyOutput:
        """Action distribution N(Σ_j w_j μ_j, σ_k²), value, β·commitment (Eq. 4.9) and metrics.

        ``aux`` (batch means): ``commitment`` (Σ_j commitment_j), ``perplexity`` and ``codes_used`` of the
        selected codes (``e*`` for union, the newest slice's choice for per_slice), ``w/j`` the mean
        composer weight of slot ``j`` for every preallocated slot, and for union ``code_slice/j`` the
        fraction of samples whose ``e*`` lies in slice ``j``.
        """
        self._check_params(params, "apply")
        obs = self._check_obs(obs, "apply")
        return _apply_jit(self, params, obs)

    def _apply_core(self, params: dict, obs: jax.Array) -> PolicyOutput:
        lead = obs.shape[:-1]
        flat_obs = obs.reshape(-1, obs.shape[-1])
        f = self._forward(params, flat_obs)
        value = self._flat_value(params, flat_obs, f)
        c = self.config
        cap = c.capacity
        hist = jax.nn.one_hot(f.code, cap, dtype=jnp.float32)
        aux = {
            "commitment": f.commitment,
            "perplexity": vq.perplexity(hist),
            "codes_used": jnp.sum(jnp.sum(hist, axis=0) > 0).astype(jnp.float32),
        }
        w_mean = jnp.mean(f.weights, axis=0)  # one reduction for all slots (this runs every PPO minibatch step)
        for j in range(c.max_behaviours):
            aux[f"w/{j}"] = w_mean[j]
        if c.query == "union":
            slice_of = codebook_from_params(params["codebook"], c).slice_id[f.code]
            slice_frac = jnp.mean(jax.nn.one_hot(slice_of, c.max_behaviours, dtype=jnp.float32), axis=0)
            for j in range(c.max_behaviours):
                aux[f"code_slice/{j}"] = slice_frac[j]
        a = c.action_size
        dist = self._dist(f.loc.reshape(lead + (a,)), f.scale.reshape(lead + (a,)))
        return PolicyOutput(dist=dist, value=value.reshape(lead), aux_loss=c.commitment_weight * f.commitment, aux=aux)

    def value(self, params: dict, obs: jax.Array) -> jax.Array:
        """Critic of slot ``k-1`` for ``obs`` of shape ``(..., observation_size)``; returns shape ``(...)``."""
        self._check_params(params, "value")
        obs = self._check_obs(obs, "value")
        return _value_jit(self, params, obs)

    def _value_core(self, params: dict, obs: jax.Array) -> jax.Array:
        lead = obs.shape[:-1]
        return self._flat_value(params, obs.reshape(-1, obs.shape[-1]), None).reshape(lead)

    def trainable_mask(self, params: dict) -> dict:
        """True only for slot ``k-1`` (its encoders, composer, decoder D_k and critic); every other slot
        (so the frozen decoders D_j, j < k) and the whole codebook are False (§4.4.2, Alg. 4.1 line 9)."""
        # structure only: optax.masked (core.ppo) also calls this on gradient trees, whose values mean nothing here
        self._check_params(params, "trainable_mask", values=False)
        k = self.behaviour
        slots = {
            name: jax.tree.map(lambda _, t=(name == f"slot_{k - 1}"): t, slot) for name, slot in params["slots"].items()
        }
        return {"slots": slots, "codebook": jax.tree.map(lambda _: False, params["codebook"])}

    def post_update(self, params: dict, obs: jax.Array, key: jax.Array) -> tuple[dict, dict]:
        """EMA update of the newest slice only (§4.3.2, §4.4.2.3), on the rollout's observations.

        Assignments are those of the forward pass (see the module docstring). All other slices keep
        codes and EMA statistics bit-identical; ``usage`` counts the selections of every code (frozen
        ones too). With ``dead_code_threshold`` set, newest-slice codes whose EMA count fell below it
        are restarted from task latents of this batch (:func:`jaxprior.core.vq.restart_dead_codes`).
        """
        self._check_params(params, "post_update")
        obs = self._check_obs(obs, "post_update")
        return _post_update_jit(self, params, obs, key)

    def _post_update_core(self, params: dict, obs: jax.Array, key: jax.Array) -> tuple[dict, dict]:
        c, k = self.config, self.behaviour
        flat_obs = obs.reshape(-1, obs.shape[-1])
        slot = self._slot(params, k - 1)
        _, z_code = self._task_code(slot, flat_obs[:, c.window_size :])
        z_code = jax.lax.stop_gradient(z_code)
        cb = codebook_from_params(params["codebook"], c)
        qb = self._query_book(params)
        if c.query == "union":
            idx = vq.quantize(qb, z_code).indices  # (N,)
            z_in = z_code
            newest_idx = jnp.where(cb.slice_id[idx] == k - 1, idx, -1)
        else:
            idx = vq.nearest_per_slice(qb, z_code).indices[:, :k]  # (N, k), one code per live slice
            z_in = jnp.broadcast_to(z_code[:, None], idx.shape + (c.codeword_dim,))
            newest_idx = idx[:, k - 1]
        # Only the newest slice may move, whatever the stored frozen mask says.
        work = cb.replace(frozen=cb.frozen | (cb.slice_id != k - 1))
        new = vq.ema_update(work, z_in, idx)
        metrics = {}
        if c.dead_code_threshold is not None:
            metrics["dead_codes"] = jnp.sum(vq.dead_codes(new, c.dead_code_threshold)).astype(jnp.float32)
            new = vq.restart_dead_codes(new, key, z_code, threshold=c.dead_code_threshold)
        new = new.replace(frozen=cb.frozen)
        hist = jax.nn.one_hot(newest_idx, c.capacity, dtype=jnp.float32)  # -1 rows are all zero
        counts = jnp.sum(hist, axis=0)
        metrics["ema_perplexity"] = vq.perplexity(counts)
        metrics["ema_codes_used"] = jnp.sum(counts > 0).astype(jnp.float32)
        metrics["newest_slice_frac"] = jnp.mean((newest_idx >= 0).astype(jnp.float32))
        return {**params, "codebook": codebook_to_params(new)}, metrics

    # ------------------------------------------------------------------ growth and analysis
    def grow(self, params: dict, key: jax.Array, obs: Optional[jax.Array] = None) -> dict:
        """Params of behaviour ``k + 1`` from trained params of behaviour ``k`` (§4.4.1.3, §4.4.2).

        Freezes every current slice (C_1..C_k), allocates slice ``k`` (behaviour ``k + 1``) with
        ``codes_per_behaviour`` codes, initialised from the task latents ``z_task`` of slot ``k-1`` on
        ``obs`` (``(..., observation_size)``, normalised like PPO's inputs) when ``grow_init='latent'``
        and ``obs`` is given, else randomly on the unit sphere; with ``grow_copy`` slot ``k``'s encoders,
        composer and critic start as copies of slot ``k-1``'s (decoder ``D_{k+1}`` stays fresh). The
        tree structure, shapes and dtypes of ``params`` are unchanged. Use with :meth:`next_behaviour`.
        """
        self._check_params(params, "grow")
        c, k = self.config, self.behaviour
        if k >= c.max_behaviours:
            raise ValueError(
                f"StridePolicy.grow: behaviour {k} is the last preallocated slot (max_behaviours={c.max_behaviours})"
            )
        cb = codebook_from_params(params["codebook"], c)
        n = _concrete(cb.num_slices)
        if n is not None and int(n) != k:
            raise ValueError(
                f"StridePolicy.grow: params of behaviour {k} must hold exactly {k} codebook slices, got {int(n)}"
            )
        if c.grow_init == "latent" and obs is not None:
            obs = self._check_obs(obs, "grow")
        else:
            obs = None
        return _grow_jit(self, params, key, obs)

    def _grow_core(self, params: dict, key: jax.Array, obs: Optional[jax.Array]) -> dict:
        c, k = self.config, self.behaviour
        cb = codebook_from_params(params["codebook"], c)
        k_pick, k_grow = jax.random.split(key)
        init_vectors = None
        if obs is not None:
            flat_obs = obs.reshape(-1, obs.shape[-1])
            _, z_code = self._task_code(self._slot(params, k - 1), flat_obs[:, c.window_size :])
            m = flat_obs.shape[0]
            if m >= c.codes_per_behaviour:
                pick = jax.random.permutation(k_pick, m)[: c.codes_per_behaviour]
            else:
                pick = jax.random.randint(k_pick, (c.codes_per_behaviour,), 0, m)
            init_vectors = jax.lax.stop_gradient(z_code[pick])
        cb = vq.grow(vq.freeze(cb), k_grow, c.codes_per_behaviour, init_vectors=init_vectors)
        slots = dict(params["slots"])
        if c.grow_copy:
            src = slots[f"slot_{k - 1}"]
            dst = dict(slots[f"slot_{k}"])
            for name in _COPIED_ON_GROW:
                if name in src:
                    dst[name] = jax.tree.map(jnp.copy, src[name])
            slots[f"slot_{k}"] = dst
        return {"slots": slots, "codebook": codebook_to_params(cb)}

    def policy_trace(self, params: dict, obs: jax.Array) -> dict:
        """Per-step skill trace (§4.6.3) for ``obs`` of shape ``(..., observation_size)``.

        Returns arrays with the leading dims of ``obs``:

        * ``weights`` ``(..., max_behaviours)``: composer weights (zero for slots ``>= k``);
        * ``code``: global index of the selected code: ``e*`` (union), or the nearest code of the
          dominant slice (per_slice);
        * ``slice``: 0-based slice of ``code`` (slice ``j`` = behaviour ``j + 1``);
        * ``local_code``: index of ``code`` inside its slice;
        * ``dominant``: slice with the largest composer weight;
        * ``slice_codes`` ``(..., max_behaviours)``: nearest code of every slice ``< k`` (``-1`` elsewhere).
        """
        self._check_params(params, "policy_trace")
        obs = self._check_obs(obs, "policy_trace")
        return _trace_jit(self, params, obs)

    def _trace_core(self, params: dict, obs: jax.Array) -> dict:
        lead = obs.shape[:-1]
        f = self._forward(params, obs.reshape(-1, obs.shape[-1]), slice_codes=True)
        cb = codebook_from_params(params["codebook"], self.config)
        dominant = jnp.argmax(f.weights, axis=-1).astype(jnp.int32)
        if self.config.query == "union":
            code = f.code
        else:
            code = jnp.take_along_axis(f.slice_codes, dominant[:, None], axis=-1)[:, 0]
        slice_of = cb.slice_id[code]
        starts = jnp.argmax(cb.slice_id[None, :] == jnp.arange(self.config.max_behaviours)[:, None], axis=-1)
        local = code - starts[slice_of]
        out = {
            "weights": f.weights,
            "code": code,
            "slice": slice_of,
            "local_code": local.astype(jnp.int32),
            "dominant": dominant,
            "slice_codes": f.slice_codes,
        }
        return {name: v.reshape(lead + v.shape[1:]) for name, v in out.items()}


@functools.partial(jax.jit, static_argnums=0)
def _forward_jit(policy: StridePolicy, params: dict, flat_obs: jax.Array) -> StrideForward:
    return policy._forward(params, flat_obs, slice_codes=True)


@functools.partial(jax.jit, static_argnums=0)
def _apply_jit(policy: StridePolicy, params: dict, obs: jax.Array) -> PolicyOutput:
    return policy._apply_core(params, obs)


@functools.partial(jax.jit, static_argnums=0)
def _value_jit(policy: StridePolicy, params: dict, obs: jax.Array) -> jax.Array:
    return policy._value_core(params, obs)


@functools.partial(jax.jit, static_argnums=0)
def _post_update_jit(policy: StridePolicy, params: dict, obs: jax.Array, key: jax.Array) -> tuple[dict, dict]:
    return policy._post_update_core(params, obs, key)


@functools.partial(jax.jit, static_argnums=0)
def _grow_jit(policy: StridePolicy, params: dict, key: jax.Array, obs: Optional[jax.Array]) -> dict:
    return policy._grow_core(params, key, obs)


@functools.partial(jax.jit, static_argnums=0)
def _trace_jit(policy: StridePolicy, params: dict, obs: jax.Array) -> dict:
    return policy._trace_core(params, obs)
