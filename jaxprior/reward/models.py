"""The two expert priors of thesis chapter 2 (§2.2.1, §2.2.4): a dynamics VAE and an infraction VAE.

**Dynamics prior** q_D(z | I_t) (Fig. 2.3, Eq. 2.1-2.2). The input I_t = X_t..X_{t+31} is a window of
the 32 most recent values of the three Table 2.3 dynamic features (average engine power, average engine
torque, average fuel-consumption rate; :data:`jaxprior.reward.dataset.DYNAMIC_FEATURES`). An LSTM
encodes the window into one 8-d vector (its last hidden state); two MLP heads give μ and log σ² of a
diagonal Gaussian; z = μ + σ·ε (reparameterisation, Kingma & Welling 2014). A dense map of z sets the
hidden and cell state of a decoder LSTM, which is fed the ground-truth previous step (teacher forcing)
and predicts O_t = X_{t+1}..X_{t+32}. Because the previous step of target X_{t+k+1} is X_{t+k}, the
teacher-forced decoder input is I_t itself. Loss (Eq. 2.1), averaged over the batch::

    L_D = Σ_{k,f} (X_{t+k+1,f} − X̂_{t+k+1,f})²  +  β · KL(N(μ, σ²) ‖ N(0, I))      (β = 1)

The squared error is *summed* over the 32 × 3 window values, as the squared norm of Eq. 2.1 reads;
with β = 1 this is the negative ELBO of a Gaussian likelihood of fixed variance 1/2, so β = 1 needs no
further justification and is the default.

**Infraction prior** q_I(z | K_t) (Fig. 2.9, Eq. 2.3-2.4). Input: the 5 safety counters of
:data:`jaxprior.envs.excavator.events.SAFETY_INPUTS`; two dense layers of 8 units with ELU ("ELU for all layers
except outputs", §2.2.5); linear heads for μ and log σ² of a 2-d latent; from z an ELU layer of 8 and a
linear unit predict the total infractions S_t. Loss (Eq. 2.4): (S_t − Ŝ_t)² + β_I · KL(q_I ‖ N(0, I)).

Choices the thesis leaves open, and deviations (each named):

* *Safety input = counts in the recent window* (:func:`safety_inputs`, default ``mode="window"``, 32
  steps ≈ 0.53 s at 60 Hz, the dynamics window length): k_t^i is the number of infractions of type i in
  steps t−31..t and S_t = Σ_i k_t^i. Why: (a) per-step increments are zero on almost every step for
  experts *and* novices, so the model would see almost only the zero vector and the reward would be a
  one-step spike; (b) cumulative counts since the session start make the reward depend on the whole past
  (not on anything in the policy's observation, Table 2.4) and make an early infraction cost more return
  than a late one, whereas Table 2.2 charges a fixed penalty per infraction. A window sum penalises
  every infraction for the same W steps, i.e. with the same total weight wherever it happens, and lets
  the penalty grow with the number of recent infractions. ``"cumulative"`` and ``"increment"`` remain
  available for comparison.
* *Feature normalisation* (dynamics): each feature is standardised with the mean and standard deviation
  of all steps of the training experts' windows, computed once in :func:`train_dynamics_vae` and stored
  in the params (``norm_mean``, ``norm_scale``). Standardising rather than dividing by a fixed
  maximum gives every feature unit variance on expert data, which the summed MSE then weights equally;
  the statistics come from experts only, so novice inputs land outside the expert range in these units.
  The safety counts are O(1) integers and enter unscaled.
* *Sizes the thesis does not give*: latent of the dynamics VAE 8-d (same as the encoder vector), MLP heads
  with one hidden layer of 8 ELU units, decoder LSTM of 32 units. log σ² is clipped to [-10, 6] so that
  a KL reward cannot reach inf/NaN on out-of-distribution input.
* *Decoder input dropout* (``decoder_input_dropout``, default 0.25; 0 = the thesis): during training
  each teacher-forced input step is replaced by zeros with this probability ("word dropout", Bowman et
  al. 2016, "Generating Sentences from a Continuous Space"). With full teacher forcing the decoder can
  predict each step from the previous one alone, so the posterior collapses to N(0, I) and carries no
  information about the operator (the reward would then be constant); dropping inputs forces the level
  and trend of the window into z. Measured on synthetic experts (20 epochs, lr 3e-3): without dropout
  the KL term falls to 0.001 nats (collapse); with 0.25 it stays near 0.35 nats (one to two active
  dimensions).
* *Level skip* (``level_skip``, default True; False = the thesis): μ gets an extra linear term of the
  window's mean (standardised) feature values. An encoder trained on experts only has no reason to map
  unseen (novice) levels far away, and a saturating LSTM does not. Measured on the same synthetic data
  without the skip: a constant window at the novice mean level got KL(p_ND ‖ q_D) = 0.22 nats against
  κ = 0.98 (reward 0.78, almost an expert's), and with dropout 0.5 the session ROC AUC even inverted
  (0.15). With the skip the same window gets 19 nats against κ = 3.1 (reward −1), and the KL grows
  monotonically with the distance of the level from the experts'. The temporal LSTM path is unchanged.
* *β_I = 0.1 for the infraction VAE* (thesis: 1). (S − Ŝ)² + β·KL is the negative ELBO of a Gaussian
  likelihood N(S; Ŝ, β/2). With β = 1 the assumed count noise (s.d. 0.71) exceeds the spread of expert
  window counts (mostly 0, sometimes 1: s.d. ≈ 0.4 on our synthetic experts), so the optimum ignores the
  input: measured (expert data only, no count grid), the posterior collapses (KL ≈ 1e-4 nats,
  Ŝ ≈ 0.17 for every input) and R_S only survives through numerical leftovers. β = 0.1 (s.d. 0.22,
  below one infraction) makes the latent resolve single infractions (measured on the same data:
  Ŝ ≈ 0, 1.0, 2.1, 3.0 for 0-3 counts). The barrel counters are not among the Table 2.3 safety inputs,
  so, as in the thesis, barrels do not move R_S (they do lower the Table 2.2 score).
* *Count-grid coverage* (``grid_max``, default 1; 0 = the thesis): the count vectors of {0, 1}^5 (32
  vectors) are added to the infraction VAE's training inputs, tiled so that they make up about half of
  them. Experts rarely or never commit some infraction types (on our synthetic experts a counter is
  often zero in every training window); a first-layer weight of an input that is always zero receives
  no gradient, so the reward's response to that infraction type would be whatever the initialisation
  gave. Measured without tiling (the grid once among ~1000 expert vectors), a single poles-touched
  count was still predicted as Ŝ ≈ 0.46 after 150 epochs; tiled, Ŝ ≈ 0.84 after 30. Since the target
  S_t = Σ K_t is a known function of the input, the grid only teaches the encoder the definition on the
  input domain; the *expert distribution* p_NI is still computed from expert inputs only
  (:func:`jaxprior.reward.kl_reward.build_expert_prior`).
* Minibatches of an epoch come from one random permutation; the last incomplete batch of an epoch is
  dropped (a different one each epoch).

Training (§2.2.5): Adam, learning rate 1e-4, batch 8, 1000 epochs in the thesis (``epochs`` is a
parameter; CPU presets use far fewer). One epoch is one compiled call: a ``lax.scan`` over minibatches.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxprior.core import config as cfglib
from jaxprior.core.checkpoint import CheckpointError, InvalidCheckpointInputError, load_file, save_file
from jaxprior.core.config import field
from jaxprior.envs.excavator import events
from jaxprior.reward.dataset import DYNAMIC_FEATURES, Session

__all__ = [
    "DynamicsVAEConfig",
    "InfractionVAEConfig",
    "LSTM",
    "DynamicsVAE",
    "InfractionVAE",
    "PriorFileError",
    "LOGVAR_RANGE",
    "make_windows",
    "sliding_windows",
    "safety_inputs",
    "total_infractions",
    "fit_normalizer",
    "normalize",
    "dynamics_posterior",
    "infraction_posterior",
    "predict_infractions",
    "gaussian_kl_to_standard",
    "dynamics_loss",
    "infraction_loss",
    "train_dynamics_vae",
    "train_infraction_vae",
    "count_grid",
    "save_params",
    "load_params",
]

LOGVAR_RANGE = (-10.0, 6.0)
"""Clip of every predicted log σ² (σ between 0.0067 and 20): keeps KL terms finite on any input."""

SAFETY_MODES = ("window", "cumulative", "increment")


# ----------------------------------------------------------------------------------------------------
# Configs
# ----------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DynamicsVAEConfig:
    """LSTM encoder-decoder VAE of the expert dynamics (Fig. 2.3, Eq. 2.1)."""

    features: tuple[str, ...] = field(DYNAMIC_FEATURES, doc="Session columns used as X_t (Table 2.3 dynamic inputs).")
    window: int = field(32, doc="Window length x: input X_t..X_{t+x-1}, target X_{t+1}..X_{t+x} (§2.2.4).", low=2)
    encoder_hidden: int = field(8, doc="Encoder LSTM units = size of the encoded vector (8, §2.2.4).", low=1)
    head_hidden: int = field(8, doc="Hidden ELU units of the μ and log σ² MLP heads (not given in the thesis).", low=1)
    latent_dim: int = field(8, doc="Dimension of z (not given in the thesis; equal to the encoded vector).", low=1)
    decoder_hidden: int = field(32, doc="Decoder LSTM units, initialised from z by a dense map.", low=1)
    beta: float = field(1.0, doc="Weight of the KL term of Eq. 2.1 (1 = the thesis' plain sum).", low=0.0)
    decoder_input_dropout: float = field(
        0.25, doc="Probability of zeroing a teacher-forced decoder input while training (0 = thesis).", low=0.0, high=0.95
    )
    level_skip: bool = field(True, doc="Add a linear map of the window mean to μ (False = thesis; see module doc).")

    def __post_init__(self):
        cfglib.validate(self)


@dataclasses.dataclass(frozen=True)
class InfractionVAEConfig:
    """Dense VAE of the expert infractions (Fig. 2.9, Eq. 2.4)."""

    inputs: tuple[str, ...] = field(events.SAFETY_INPUTS, doc="Counters forming K_t (Table 2.3 safety column).")
    hidden: tuple[int, ...] = field((8, 8), doc="Dense ELU layers of the encoder (two of 8 units, §2.2.4).", low=1)
    latent_dim: int = field(2, doc="Dimension of z (2-d, §2.2.1).", low=1)
    head_hidden: int = field(8, doc="ELU units of the S_t prediction head before its linear output.", low=1)
    beta: float = field(0.1, doc="Weight of the KL term of Eq. 2.4 (thesis: 1; see the module docstring).", low=0.0)
    mode: str = field("window", doc="Safety input: recent-window counts, cumulative counts or per-step increments.",
                      choices=SAFETY_MODES)
    window: int = field(32, doc="Steps summed in mode 'window' (32 = the dynamics window, 0.53 s at 60 Hz).", low=1)
    grid_max: int = field(
        1, doc="Train also on every count vector in {0..grid_max}^5, ~half the inputs (0 = thesis).", low=0
    )

    def __post_init__(self):
        cfglib.validate(self)


# ----------------------------------------------------------------------------------------------------
# Networks
# ----------------------------------------------------------------------------------------------------


def _clip_logvar(logvar: jax.Array) -> jax.Array:
    return jnp.clip(logvar, *LOGVAR_RANGE)


class LSTM(nn.Module):
    """One LSTM layer over ``(B, T, F)`` (Hochreiter & Schmidhuber 1997; gates i, f, g, o).

    ``__call__(inputs, initial_carry=None) -> ((c_T, h_T), h_1..T)``. The input projection of all steps
    is one matmul outside the time loop, and the loop is a plain ``lax.scan`` over the recurrent matmul
    (no module call inside the scan, which keeps tracing cheap). Forget-gate bias starts at 1
    (Jozefowicz et al. 2015); recurrent kernel orthogonal, input kernel LeCun-normal.
    """

    features: int

    @nn.compact
    def __call__(self, inputs: jax.Array, initial_carry: tuple[jax.Array, jax.Array] | None = None):
        h_dim = self.features

        def bias_init(key, shape, dtype=jnp.float32):
            return jnp.zeros(shape, dtype).at[h_dim : 2 * h_dim].set(1.0)

        x_proj = nn.Dense(4 * h_dim, bias_init=bias_init, name="input")(inputs)  # (B, T, 4H)
        w_h = self.param("recurrent_kernel", nn.initializers.orthogonal(), (h_dim, 4 * h_dim))
        if initial_carry is None:
            zeros = jnp.zeros(inputs.shape[:-2] + (h_dim,), x_proj.dtype)
            initial_carry = (zeros, zeros)

        def step(carry, x_t):
            c, h = carry
            i, f, g, o = jnp.split(x_t + h @ w_h, 4, axis=-1)
            c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
            h = jax.nn.sigmoid(o) * jnp.tanh(c)
            return (c, h), h

        carry, hs = jax.lax.scan(step, initial_carry, jnp.moveaxis(x_proj, -2, 0))
        return carry, jnp.moveaxis(hs, 0, -2)


class DynamicsVAE(nn.Module):
    """Fig. 2.3. ``__call__(inputs (B,x,F), key, train) -> (prediction (B,x,F), μ, log σ²)``."""

    config: DynamicsVAEConfig

    def setup(self):
        c = self.config
        self.encoder = LSTM(c.encoder_hidden, name="encoder")
        self.mu_hidden = nn.Dense(c.head_hidden, name="mu_hidden")
        self.mu_out = nn.Dense(c.latent_dim, name="mu_out")
        if c.level_skip:
            self.mu_level = nn.Dense(c.latent_dim, use_bias=False, name="mu_level")
        self.logvar_hidden = nn.Dense(c.head_hidden, name="logvar_hidden")
        self.logvar_out = nn.Dense(c.latent_dim, name="logvar_out")
        self.init_state = nn.Dense(2 * c.decoder_hidden, name="init_state")
        self.decoder = LSTM(c.decoder_hidden, name="decoder")
        self.readout = nn.Dense(len(c.features), name="readout")

    def encode(self, inputs: jax.Array) -> tuple[jax.Array, jax.Array]:
        (_, h), _ = self.encoder(inputs)
        mu = self.mu_out(nn.elu(self.mu_hidden(h)))
        if self.config.level_skip:
            mu = mu + self.mu_level(jnp.mean(inputs, axis=-2))
        logvar = _clip_logvar(self.logvar_out(nn.elu(self.logvar_hidden(h))))
        return mu, logvar

    def decode(self, z: jax.Array, decoder_inputs: jax.Array) -> jax.Array:
        c0, h0 = jnp.split(self.init_state(z), 2, axis=-1)
        _, ys = self.decoder(decoder_inputs, initial_carry=(c0, jnp.tanh(h0)))
        return self.readout(ys)

    def __call__(self, inputs: jax.Array, key: jax.Array, train: bool = False):
        mu, logvar = self.encode(inputs)
        k_eps, k_drop = jax.random.split(key)
        z = mu + jnp.exp(0.5 * logvar) * jax.random.normal(k_eps, mu.shape, mu.dtype)
        decoder_inputs = inputs
        p = self.config.decoder_input_dropout
        if train and p > 0:
            keep = jax.random.bernoulli(k_drop, 1.0 - p, inputs.shape[:-1] + (1,))
            decoder_inputs = jnp.where(keep, inputs, 0.0)
        return self.decode(z, decoder_inputs), mu, logvar


class InfractionVAE(nn.Module):
    """Fig. 2.9. ``__call__(safety (B,5), key) -> (Ŝ (B,), μ, log σ²)``."""

    config: InfractionVAEConfig

    def setup(self):
        c = self.config
        self.hidden = [nn.Dense(h, name=f"dense_{i}") for i, h in enumerate(c.hidden)]
        self.mu_out = nn.Dense(c.latent_dim, name="mu_out")
        self.logvar_out = nn.Dense(c.latent_dim, name="logvar_out")
        self.head_hidden = nn.Dense(c.head_hidden, name="head_hidden")
        self.head_out = nn.Dense(1, name="head_out")

    def encode(self, safety: jax.Array) -> tuple[jax.Array, jax.Array]:
        h = safety
        for layer in self.hidden:
            h = nn.elu(layer(h))
        return self.mu_out(h), _clip_logvar(self.logvar_out(h))

    def head(self, z: jax.Array) -> jax.Array:
        return self.head_out(nn.elu(self.head_hidden(z)))[..., 0]

    def __call__(self, safety: jax.Array, key: jax.Array, train: bool = False):
        mu, logvar = self.encode(safety)
        z = mu + jnp.exp(0.5 * logvar) * jax.random.normal(key, mu.shape, mu.dtype)
        return self.head(z), mu, logvar


# ----------------------------------------------------------------------------------------------------
# Data preparation
# ----------------------------------------------------------------------------------------------------


def _as_matrix(data: Session | np.ndarray, names: Sequence[str], what: str) -> np.ndarray:
    if isinstance(data, Session):
        return data.features(names)
    x = np.asarray(data, np.float64)
    if x.ndim != 2 or x.shape[1] != len(names):
        raise ValueError(
            f"{what}: expected a Session or a (steps, {len(names)}) array of {list(names)}, got shape {x.shape}"
        )
    return x


def sliding_windows(x: np.ndarray, window: int, stride: int = 1) -> np.ndarray:
    """All windows ``x[t:t+window]`` for t = 0, stride, ... : ``(n, window, F)`` (a copy)."""
    x = np.asarray(x)
    if x.ndim != 2:
        raise ValueError(f"sliding_windows: expected a (steps, features) array, got shape {x.shape}")
    if stride < 1:
        raise ValueError(f"sliding_windows: stride must be >= 1, got {stride}")
    n = (len(x) - window) // stride + 1
    if n < 1:
        raise ValueError(f"sliding_windows: {len(x)} steps are fewer than one window of {window}")
    view = np.lib.stride_tricks.sliding_window_view(x, window, axis=0)  # (T-w+1, F, w)
    return np.ascontiguousarray(view[::stride].transpose(0, 2, 1)[:n])


def make_windows(
    session: Session | np.ndarray,
    window: int = 32,
    *,
    features: Sequence[str] = DYNAMIC_FEATURES,
    stride: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Training pairs of §2.2.1: inputs I_t = X_t..X_{t+w-1} and targets O_t = X_{t+1}..X_{t+w}.

    ``session`` is a :class:`Session` (its ``features`` columns are read) or a ``(steps, F)`` array.
    Returns ``(inputs, targets)``, each ``(n, window, F)`` float32 with n = (steps − window − 1)//stride + 1,
    in the session's raw units (normalisation happens inside the model functions).
    """
    x = _as_matrix(session, features, "make_windows")
    pairs = sliding_windows(x, window + 1, stride)
    return pairs[:, :-1].astype(np.float32), pairs[:, 1:].astype(np.float32)


def safety_inputs(
    data: Session | np.ndarray,
    mode: str = "window",
    window: int = 32,
    *,
    inputs: Sequence[str] = events.SAFETY_INPUTS,
) -> np.ndarray:
    """K_t of Eq. 2.3 at every step: ``(steps, 5)`` float32 (see the module docstring for the modes).

    ``data`` is a :class:`Session` or a ``(steps, 5)`` array of per-step counter increments in
    ``inputs`` order. ``"window"``: counts in steps t−window+1..t (fewer at the session start);
    ``"cumulative"``: counts in steps 0..t; ``"increment"``: counts of step t.
    """
    if mode not in SAFETY_MODES:
        raise ValueError(f"safety_inputs: mode {mode!r} not in {SAFETY_MODES}")
    inc = np.asarray(data.counter_increments(inputs) if isinstance(data, Session) else data, np.float64)
    if inc.ndim != 2 or inc.shape[1] != len(inputs):
        raise ValueError(
            f"safety_inputs: expected (steps, {len(inputs)}) increments of {list(inputs)}, got shape {inc.shape}"
        )
    if mode == "increment":
        return inc.astype(np.float32)
    cum = np.cumsum(inc, axis=0)
    if mode == "cumulative":
        return cum.astype(np.float32)
    out = cum.copy()
    out[window:] -= cum[:-window]
    return out.astype(np.float32)


def total_infractions(safety: jax.Array | np.ndarray) -> jax.Array:
    """S_t of Eq. 2.4: the sum of the safety counts."""
    return jnp.sum(jnp.asarray(safety, jnp.float32), axis=-1)


def fit_normalizer(inputs: np.ndarray, min_scale: float = 1e-6) -> dict[str, np.ndarray]:
    """Per-feature mean and standard deviation over every step of ``inputs`` (..., F).

    A feature whose standard deviation is below ``min_scale`` (constant on the training experts) gets
    scale 1 so that it is centred but not blown up.
    """
    x = np.asarray(inputs, np.float64).reshape(-1, np.shape(inputs)[-1])
    mean = x.mean(0)
    std = x.std(0)
    scale = np.where(std < min_scale, 1.0, std)
    return {"mean": mean.astype(np.float32), "scale": scale.astype(np.float32)}


def normalize(params: Mapping[str, Any], x: jax.Array) -> jax.Array:
    """Raw-unit features -> the standardised units the dynamics network works in."""
    return (jnp.asarray(x, jnp.float32) - params["norm_mean"]) / params["norm_scale"]


# ----------------------------------------------------------------------------------------------------
# Pure model functions (params = {"net": ..., "norm_mean": ..., "norm_scale": ...} for dynamics)
# ----------------------------------------------------------------------------------------------------


def _check_trailing(x: jax.Array, shape: tuple[int, ...], what: str) -> None:
    if tuple(x.shape[-len(shape):]) != shape or x.ndim < len(shape) + 1:
        raise ValueError(f"{what}: expected shape (B, {', '.join(map(str, shape))}), got {tuple(x.shape)}")


def dynamics_posterior(params: Mapping[str, Any], config: DynamicsVAEConfig, windows: jax.Array):
    """q_D(z | window) for raw-unit windows ``(B, window, F)``: returns ``(μ, log σ²)``, each (B, latent)."""
    windows = jnp.asarray(windows, jnp.float32)
    _check_trailing(windows, (config.window, len(config.features)), "dynamics_posterior")
    return DynamicsVAE(config).apply({"params": params["net"]}, normalize(params, windows), method=DynamicsVAE.encode)


def infraction_posterior(params: Mapping[str, Any], config: InfractionVAEConfig, safety: jax.Array):
    """q_I(z | K_t) for safety counts ``(B, 5)``: returns ``(μ, log σ²)``, each (B, latent)."""
    safety = jnp.asarray(safety, jnp.float32)
    _check_trailing(safety, (len(config.inputs),), "infraction_posterior")
    return InfractionVAE(config).apply({"params": params["net"]}, safety, method=InfractionVAE.encode)


def predict_infractions(params: Mapping[str, Any], config: InfractionVAEConfig, safety: jax.Array) -> jax.Array:
    """Ŝ_t at the posterior mean z = μ: the infraction head's estimate of the total counts (B,)."""
    mu, _ = infraction_posterior(params, config, safety)
    return InfractionVAE(config).apply({"params": params["net"]}, mu, method=InfractionVAE.head)


def gaussian_kl_to_standard(mu: jax.Array, logvar: jax.Array) -> jax.Array:
    """KL(N(μ, σ²) ‖ N(0, I)) summed over the last axis (Kingma & Welling 2014, App. B)."""
    return 0.5 * jnp.sum(mu**2 + jnp.exp(logvar) - 1.0 - logvar, axis=-1)


def dynamics_loss(net_params, config: DynamicsVAEConfig, inputs, targets, key, train: bool = False):
    """Eq. 2.1 on *normalised* windows: ``(loss, {"recon", "kl"})``, batch means."""
    pred, mu, logvar = DynamicsVAE(config).apply({"params": net_params}, inputs, key, train)
    recon = jnp.mean(jnp.sum((pred - targets) ** 2, axis=(-2, -1)))
    kl = jnp.mean(gaussian_kl_to_standard(mu, logvar))
    return recon + config.beta * kl, {"recon": recon, "kl": kl}


def infraction_loss(net_params, config: InfractionVAEConfig, safety, key, train: bool = False):
    """Eq. 2.4: ``(loss, {"recon", "kl"})`` with S_t the sum of the safety counts, batch means."""
    pred, mu, logvar = InfractionVAE(config).apply({"params": net_params}, safety, key, train)
    recon = jnp.mean((total_infractions(safety) - pred) ** 2)
    kl = jnp.mean(gaussian_kl_to_standard(mu, logvar))
    return recon + config.beta * kl, {"recon": recon, "kl": kl}


# ----------------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------------


def _check_schedule(n: int, epochs: int, batch_size: int, what: str) -> None:
    if epochs < 1:
        raise ValueError(f"{what}: epochs must be >= 1, got {epochs}")
    if batch_size < 1 or n < batch_size:
        raise ValueError(f"{what}: {n} training examples cannot fill one batch of {batch_size}")


def _fit(
    loss_fn: Callable,
    net_params: Any,
    train_data: tuple[np.ndarray, ...],
    heldout_data: tuple[np.ndarray, ...] | None,
    *,
    key: jax.Array,
    epochs: int,
    batch_size: int,
    lr: float,
    what: str,
) -> tuple[Any, dict[str, np.ndarray]]:
    """Adam over shuffled minibatches; one jitted ``lax.scan`` per epoch. ``loss_fn(p, *batch, key, train)``."""
    n = int(train_data[0].shape[0])
    _check_schedule(n, epochs, batch_size, what)
    n_batches = n // batch_size
    optimizer = optax.adam(lr)
    data = tuple(jnp.asarray(a) for a in train_data)

    @jax.jit
    def epoch(params, opt_state, data, key):
        k_perm, k_steps = jax.random.split(key)
        perm = jax.random.permutation(k_perm, n)[: n_batches * batch_size].reshape(n_batches, batch_size)

        def step(carry, xs):
            params, opt_state = carry
            idx, k = xs
            batch = tuple(a[idx] for a in data)
            (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *batch, k, True)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), (loss, aux)

        (params, opt_state), (losses, auxs) = jax.lax.scan(
            step, (params, opt_state), (perm, jax.random.split(k_steps, n_batches))
        )
        return params, opt_state, jnp.mean(losses), jax.tree.map(jnp.mean, auxs)

    @jax.jit
    def evaluate(params, data, key):
        loss, aux = loss_fn(params, *data, key, False)
        return loss, aux

    history: dict[str, list[float]] = {k: [] for k in ("train_loss", "train_recon", "train_kl")}
    if heldout_data is not None:
        history.update({k: [] for k in ("heldout_loss", "heldout_recon", "heldout_kl")})
        heldout = tuple(jnp.asarray(a) for a in heldout_data)
    opt_state = optimizer.init(net_params)
    k_eval = jax.random.fold_in(key, 0x5EED)  # the same ε for every held-out evaluation
    for e in range(epochs):
        net_params, opt_state, loss, aux = epoch(net_params, opt_state, data, jax.random.fold_in(key, e))
        history["train_loss"].append(float(loss))
        history["train_recon"].append(float(aux["recon"]))
        history["train_kl"].append(float(aux["kl"]))
        if heldout_data is not None:
            h_loss, h_aux = evaluate(net_params, heldout, k_eval)
            history["heldout_loss"].append(float(h_loss))
            history["heldout_recon"].append(float(h_aux["recon"]))
            history["heldout_kl"].append(float(h_aux["kl"]))
        if not np.isfinite(history["train_loss"][-1]):
            raise FloatingPointError(f"{what}: the training loss became {history['train_loss'][-1]} at epoch {e}")
    return net_params, {k: np.asarray(v, np.float64) for k, v in history.items()}


def _pair(windows: Any, config: DynamicsVAEConfig, what: str) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(windows, (tuple, list)) or len(windows) != 2:
        raise ValueError(f"{what}: expected (inputs, targets) as returned by make_windows, got {type(windows).__name__}")
    inputs, targets = (np.asarray(w, np.float32) for w in windows)
    shape = (config.window, len(config.features))
    if inputs.ndim != 3 or inputs.shape[1:] != shape or targets.shape != inputs.shape:
        raise ValueError(
            f"{what}: expected inputs and targets of shape (N, {shape[0]}, {shape[1]}), "
            f"got {inputs.shape} and {targets.shape}"
        )
    return inputs, targets


def train_dynamics_vae(
    windows: tuple[np.ndarray, np.ndarray],
    *,
    key: jax.Array,
    epochs: int,
    batch_size: int = 8,
    lr: float = 1e-4,
    config: DynamicsVAEConfig = DynamicsVAEConfig(),
    heldout: tuple[np.ndarray, np.ndarray] | None = None,
    normalizer: Mapping[str, np.ndarray] | None = None,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Trains the dynamics VAE (Eq. 2.1) on raw-unit ``(inputs, targets)`` windows of the training experts.

    The normaliser is fitted on ``windows`` unless given. Returns ``(params, history)``: params
    ``{"net", "norm_mean", "norm_scale"}`` and per-epoch ``train_*`` (mean over the epoch's minibatches)
    and, with ``heldout``, ``heldout_*`` losses (whole held-out set, no dropout, fixed ε).
    """
    inputs, targets = _pair(windows, config, "train_dynamics_vae")
    _check_schedule(len(inputs), epochs, batch_size, "train_dynamics_vae")
    norm = dict(normalizer) if normalizer is not None else fit_normalizer(inputs)
    params: dict[str, Any] = {
        "norm_mean": jnp.asarray(norm["mean"], jnp.float32),
        "norm_scale": jnp.asarray(norm["scale"], jnp.float32),
    }
    k_init, k_fit = jax.random.split(key)
    model = DynamicsVAE(config)
    params["net"] = jax.jit(model.init)(k_init, jnp.zeros((1, *inputs.shape[1:]), jnp.float32), k_init)["params"]
    train_data = (np.asarray(normalize(params, inputs)), np.asarray(normalize(params, targets)))
    heldout_data = None
    if heldout is not None:
        h_in, h_tg = _pair(heldout, config, "train_dynamics_vae(heldout)")
        heldout_data = (np.asarray(normalize(params, h_in)), np.asarray(normalize(params, h_tg)))

    def loss_fn(p, x, y, k, train):
        return dynamics_loss(p, config, x, y, k, train)

    params["net"], history = _fit(
        loss_fn, params["net"], train_data, heldout_data, key=k_fit, epochs=epochs, batch_size=batch_size, lr=lr,
        what="train_dynamics_vae",
    )
    return params, history


def count_grid(n_inputs: int, max_count: int) -> np.ndarray:
    """All count vectors of {0, ..., max_count}^n_inputs, ``((max_count+1)^n_inputs, n_inputs)`` float32."""
    axes = [np.arange(max_count + 1, dtype=np.float32)] * n_inputs
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n_inputs)


def train_infraction_vae(
    safety: np.ndarray,
    *,
    key: jax.Array,
    epochs: int,
    batch_size: int = 8,
    lr: float = 1e-4,
    config: InfractionVAEConfig = InfractionVAEConfig(),
    heldout: np.ndarray | None = None,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Trains the infraction VAE (Eq. 2.4) on safety vectors ``(N, 5)`` (:func:`safety_inputs`) plus
    the count grid of ``config.grid_max`` (module docstring).

    Returns ``(params, history)`` like :func:`train_dynamics_vae`; params ``{"net"}``.
    """
    def check(a, what):
        a = np.asarray(a, np.float32)
        if a.ndim != 2 or a.shape[1] != len(config.inputs):
            raise ValueError(f"{what}: expected safety vectors of shape (N, {len(config.inputs)}), got {a.shape}")
        return a

    x = check(safety, "train_infraction_vae")
    _check_schedule(len(x), epochs, batch_size, "train_infraction_vae")
    if config.grid_max > 0:
        grid = count_grid(len(config.inputs), config.grid_max)
        x = np.concatenate([x, np.tile(grid, (max(1, len(x) // len(grid)), 1))])
    h = None if heldout is None else (check(heldout, "train_infraction_vae(heldout)"),)
    k_init, k_fit = jax.random.split(key)
    net = jax.jit(InfractionVAE(config).init)(k_init, jnp.zeros((1, x.shape[1]), jnp.float32), k_init)["params"]

    def loss_fn(p, s, k, train):
        return infraction_loss(p, config, s, k, train)

    net, history = _fit(
        loss_fn, net, (x,), h, key=k_fit, epochs=epochs, batch_size=batch_size, lr=lr, what="train_infraction_vae"
    )
    return {"net": net}, history


# ----------------------------------------------------------------------------------------------------
# Saving and loading frozen params: one checkpoint file (jaxprior.core.checkpoint.save_file)
# ----------------------------------------------------------------------------------------------------

#: The errors of a prior file are the checkpoint module's (one set of messages for every saved array file):
#: :class:`~jaxprior.core.checkpoint.CheckpointNotFoundError` for a missing file,
#: :class:`~jaxprior.core.checkpoint.CorruptCheckpointError` for a truncated or damaged one; a file that reads but
#: is not the expected prior raises this base class.
PriorFileError = CheckpointError


def save_params(path: str | os.PathLike, params: Mapping[str, Any], meta: Mapping[str, Any] | None = None) -> Path:
    """Writes a nested dict of arrays and JSON ``meta`` as one checkpoint file (atomically, via rename): the format
    of every saved array file of jaxprior (:func:`jaxprior.core.checkpoint.save_file`: each leaf's shape, dtype and
    CRC-32 in its index, checked by :func:`load_params`)."""
    try:
        return save_file(path, params, meta)
    except InvalidCheckpointInputError as err:
        raise ValueError(f"save_params({path}): {err}") from err


def load_params(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, Any]]:
    """Reads a file of :func:`save_params` (:func:`jaxprior.core.checkpoint.load_file`; a prior written before that
    format, ``jaxprior-reward-params/1``, is still read): ``(params as nested dict of numpy arrays, meta)``."""
    return load_file(path)
