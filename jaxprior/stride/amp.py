"""Adversarial motion prior (AMP, Peng et al. 2021) as a PPO :class:`~jaxprior.core.ppo.Hook` (thesis §4.4.1.3).

STRIDE's style reward "follow[s] the process outlined in Xu et al. (2023a) to train the discriminator and
compute the reward" (§4.4.1.3), which is AMP's: a discriminator ``D`` scores short windows of consecutive
character states (:mod:`jaxprior.stride.motion.amp_obs`, ``amp_frames * 62`` features), real ones from reference
clips (:class:`~jaxprior.stride.motion.amp_obs.ReferenceSampler`) and fake ones from the policy; the policy is
rewarded for windows that ``D`` takes for real.

Objective (``l(x)`` = the MLP's logit, ``D(x) = sigmoid(l(x))``, inputs normalised, see below)::

    bce   : L_D = E_ref[-log D(x)] + E_agent[-log(1 - D(x))] + w_gp/2 · E_ref ||∇_x l(x)||²
    lsgan : L_D = E_ref[(l(x) - 1)²] + E_agent[(l(x) + 1)²] + w_gp/2 · E_ref ||∇_x l(x)||²   (AMP Eq. 8)

Style reward (per transition, added inside the compiled rollout)::

    bce   : r_style = -log(1 - D(x)) = softplus(l(x)), clipped above at -log(min_prob)
    lsgan : r_style = max(0, 1 - 0.25 (l(x) - 1)²)                                            (AMP Eq. 9)

The hook's reward is ``w_task·r_task + w_style·r_style`` (AMP Eq. 4).  :mod:`jaxprior.core.ppo` adds every
hook's reward to ``reward_scale · r_env``; this hook therefore returns ``(w_task - 1)·r_env +
w_style·r_style``, so with PPO's ``reward_scale = 1`` (the default) the learner's reward is exactly
``w_task·r_task + w_style·r_style``.  The env's task reward is ``r_env``; the discriminator input is the
env's ``info["amp_obs"]`` of the pre-reset transition (:class:`jaxprior.stride.task_env.HumanoidTaskEnv`
provides it), so no features are recomputed here.

Discriminator update (runs in :meth:`AMPHook.update`, i.e. inside the same compiled PPO iteration):
``disc_steps`` Adam steps, each on ``batch_size`` reference windows and ``batch_size`` agent windows of
which a fraction ``replay_fraction`` comes from a fixed-size ring buffer of past agent windows (AMP's
replay buffer, which keeps ``D`` from forgetting older policies) and the rest from the current rollout.
Until the buffer holds data, all agent windows are fresh.  After the steps the rollout's windows
(a random subset if there are more than ``buffer_size``) are written into the ring.

Choices and deviations (named; none of them is fixed by the thesis):

* **BCE by default** (our choice; AMP itself uses the least-squares loss, available as
  ``loss='lsgan'``).  With BCE the reward ``-log(1 - D)`` is unbounded as ``D → 1``; we clip ``1 - D`` at
  ``min_prob`` (reward ≤ -log(min_prob) ≈ 9.2 for 1e-4), computed stably as ``min(softplus(l), -log
  min_prob)``.
* **Gradient penalty on the logit** with respect to the *normalised* input, on reference samples only
  (AMP's "zero-centred" penalty, Mescheder et al. 2018's R1); for BCE this is the penalty on the
  pre-sigmoid score, as in AMP where the score itself is penalised.
* **Input normalisation** (``normalizer``): ``"reference"`` (default) uses fixed statistics of the
  reference windows (mean, std floored at ``norm_min_std``), computed once in :meth:`AMPHook.init`; they
  keep ``D``'s input map still while it trains. Their weakness: a feature that barely moves in the
  reference (std at the floor) puts agent windows tens of standard deviations out, so even an untrained
  ``D`` has logits of |l| ≈ 15-40 there and a trained one separates agent from reference on that feature
  alone (seen on the humanoid cpu preset, docs/results/ch4_cpu.md). ``"running"`` is what AMP's code
  does: running mean/variance (Chan et al. 1979, :func:`jaxprior.core.rl.running_stats_update`) over the
  reference windows and every rollout's agent windows together with as many fresh reference windows,
  so the scale of each feature covers where the agent actually is; it is updated after each
  iteration's discriminator steps.
* ``disc_steps`` per iteration: Table 4.1 gives B = 256 and E = 5 over H × N_env = 4096 transitions,
  i.e. 5 × 16 = 80 minibatch steps per iteration; the ``paper`` preset (``experiments/stride.py``) runs 80 discriminator steps of
  B = 256 at the discriminator learning rate α_D = 1e-5 (Table 4.1).  Widths (1024, 512), ReLU,
  w_gp = 10, w_task = w_style = 0.5 and a 100k-window buffer are AMP's values (Peng et al. 2021).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxprior.core import config as cfglib
from jaxprior.core.config import field
from jaxprior.core import rl
from jaxprior.core.networks import ACTIVATIONS
from jaxprior.core.ppo import Hook, StepData
from jaxprior.stride.motion.amp_obs import ReferenceSampler


@dataclasses.dataclass(frozen=True)
class AMPConfig:
    """Hyper-parameters of :class:`AMPHook` (defaults: CPU-sized; Table 4.1 / AMP values: :func:`experiments.stride.paper_amp_config`)."""

    hidden: tuple[int, ...] = field((256, 256), doc="Hidden widths of the discriminator MLP (AMP: 1024, 512).", low=1)
    activation: Literal["relu", "tanh", "swish", "elu"] = field("relu", doc="Hidden activation of D (AMP: ReLU).")
    loss: Literal["bce", "lsgan"] = field("bce", doc="Discriminator objective: binary cross-entropy or AMP's least squares.")
    gradient_penalty: float = field(10.0, doc="w_gp: weight of w_gp/2 · E_ref ||∇ l||² (AMP: 10).", low=0.0)
    learning_rate: float = field(1e-4, doc="Adam step size of D (Table 4.1: α_D = 1e-5).", low=0.0)
    max_grad_norm: float = field(1.0, doc="Global-norm clipping of D's gradient.", low=0.0)
    batch_size: int = field(256, doc="Reference windows and agent windows per discriminator step (each).", low=1)
    disc_steps: int = field(8, doc="Discriminator Adam steps per PPO iteration.", low=1)
    buffer_size: int = field(16_384, doc="Capacity of the agent-window replay ring (AMP: 100k).", low=1)
    replay_fraction: float = field(0.5, doc="Fraction of each agent batch drawn from the replay ring.", low=0.0, high=1.0)
    task_weight: float = field(0.5, doc="w_task in w_task·r_task + w_style·r_style (AMP: 0.5).", low=0.0)
    style_weight: float = field(0.5, doc="w_style in w_task·r_task + w_style·r_style (AMP: 0.5).", low=0.0)
    min_prob: float = field(1e-4, doc="BCE reward clip: -log(max(1 - D, min_prob)).", low=1e-12, high=0.5)
    norm_min_std: float = field(1e-2, doc="Floor of the std used to normalise D's inputs.", low=1e-8)
    normalizer: Literal["reference", "running"] = field(
        "reference", doc="D's input statistics: fixed ones of the reference windows, or running ones over "
        "reference and agent windows (AMP's code); see the module docstring.")
    obs_key: str = field("amp_obs", doc="Key of the discriminator window in the env's per-step info.")

    def __post_init__(self):
        cfglib.validate(self)
        if not self.obs_key:
            raise cfglib.ConfigError("AMPConfig.obs_key: expected a non-empty info key, got ''")


class Discriminator(nn.Module):
    """MLP from a (normalised) AMP window to one logit ``l(x)``."""

    hidden: tuple[int, ...]
    activation: str = "relu"

    @nn.compact
    def __call__(self, x):
        act = ACTIVATIONS[self.activation]
        for i, h in enumerate(self.hidden):
            x = act(nn.Dense(h, name=f"dense_{i}")(x))
        return nn.Dense(1, name="logit")(x)[..., 0]


@struct.dataclass
class AMPState:
    """The hook's global state (travels in :class:`jaxprior.core.ppo.TrainState` and checkpoints).

    ``buffer (buffer_size, d)`` ring of agent windows, ``buffer_fill`` how many rows are valid,
    ``buffer_pos`` next row to write; ``mean``/``std`` the input normaliser in use (fixed for
    ``normalizer="reference"``); ``norm_stats`` the running statistics behind it (``"running"``; for
    ``"reference"`` those of the reference windows, never updated); ``reference`` the reference sampler
    (constant).
    """

    params: Any
    opt_state: Any
    buffer: jax.Array
    buffer_fill: jax.Array
    buffer_pos: jax.Array
    mean: jax.Array
    std: jax.Array
    norm_stats: rl.RunningStats
    reference: ReferenceSampler
    steps: jax.Array  # int32: discriminator updates done


def style_reward(logits: jax.Array, config: AMPConfig) -> jax.Array:
    """r_style of logits (module docstring): BCE ``min(softplus(l), -log min_prob)``; LSGAN AMP Eq. 9."""
    if config.loss == "bce":
        return jnp.minimum(jax.nn.softplus(logits), -math.log(config.min_prob))
    return jnp.maximum(0.0, 1.0 - 0.25 * (logits - 1.0) ** 2)


class AMPHook(Hook):
    """AMP style reward and discriminator learner inside the compiled PPO loop.

    Args:
      reference: an :class:`~jaxprior.stride.motion.amp_obs.ReferenceSampler` of reference windows (e.g.
        ``amp_obs.reference_sampler(motions.library(2.0, H.CONTROL_FPS), n=2)``).
      config: an :class:`AMPConfig`.
    """

    name = "amp"

    def __init__(self, reference: ReferenceSampler, config: AMPConfig = AMPConfig()):
        if not isinstance(reference, ReferenceSampler):
            raise TypeError(f"AMPHook: reference must be an amp_obs.ReferenceSampler, got {type(reference).__name__}")
        if not isinstance(config, AMPConfig):
            raise TypeError(f"AMPHook: config must be an AMPConfig, got {type(config).__name__}")
        self.reference = reference
        self.config = config
        self.observation_size = reference.observation_size
        self.net = Discriminator(tuple(config.hidden), config.activation)
        self.optimizer = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.learning_rate))

    # ------------------------------------------------------------------ model
    def logits(self, state: AMPState, x: jax.Array) -> jax.Array:
        """``l(x)`` for raw windows ``x (..., d)``."""
        x = self._check(x, "logits")
        return self.net.apply(state.params, (x - state.mean) / state.std)

    def style_reward(self, state: AMPState, x: jax.Array) -> jax.Array:
        """r_style for raw windows ``x (..., d)``."""
        return style_reward(self.logits(state, x), self.config)

    def probability(self, state: AMPState, x: jax.Array) -> jax.Array:
        """``D(x) = sigmoid(l(x))`` (for LSGAN a squashed score, only for monitoring)."""
        return jax.nn.sigmoid(self.logits(state, x))

    def input_gradient_norm(self, state: AMPState, x: jax.Array) -> jax.Array:
        """``||∇_x l(x)||`` per window w.r.t. the normalised input (what the penalty acts on)."""
        z = (self._check(x, "input_gradient_norm") - state.mean) / state.std
        g = jax.vmap(jax.grad(lambda zi: self.net.apply(state.params, zi)))(z.reshape(-1, z.shape[-1]))
        return jnp.linalg.norm(g, axis=-1).reshape(z.shape[:-1])

    def _check(self, x, fn: str) -> jax.Array:
        x = jnp.asarray(x, jnp.float32)
        if x.ndim < 1 or x.shape[-1] != self.observation_size:
            raise ValueError(
                f"AMPHook.{fn}: expected windows with last dim {self.observation_size} (the reference sampler's "
                f"{self.reference.n} frames), got shape {tuple(x.shape)}"
            )
        return x

    def loss(self, params, state: AMPState, ref: jax.Array, agent: jax.Array) -> tuple[jax.Array, dict]:
        """L_D on normalised reference and agent batches (module docstring) and its parts."""
        c = self.config
        z_ref = (ref - state.mean) / state.std
        z_agent = (agent - state.mean) / state.std
        n_ref = z_ref.shape[0]
        # One pass over [ref; agent]: the logits and, by one vector-Jacobian product with cotangent 1 on the
        # reference rows and 0 on the agent rows, the per-sample input gradients ∇_x l(x_i) of the reference
        # rows (l_i depends on x_i alone, so the VJP of Σ_i c_i l_i is c_i ∇l_i row by row). Same values as a
        # vmap of per-sample grads, with half the kernels per discriminator step (it runs 80 times an iteration).
        # This needs a discriminator without cross-sample coupling (no batch norm or the like), as this MLP is.
        logits, vjp = jax.vjp(lambda z: self.net.apply(params, z), jnp.concatenate([z_ref, z_agent], axis=0))
        l_ref, l_agent = logits[:n_ref], logits[n_ref:]
        (input_grads,) = vjp((jnp.arange(logits.shape[0]) < n_ref).astype(logits.dtype))
        if c.loss == "bce":
            data_loss = jnp.mean(jax.nn.softplus(-l_ref)) + jnp.mean(jax.nn.softplus(l_agent))
        else:
            data_loss = jnp.mean((l_ref - 1.0) ** 2) + jnp.mean((l_agent + 1.0) ** 2)
        gp = jnp.mean(jnp.sum(input_grads[:n_ref] ** 2, axis=-1))
        total = data_loss + 0.5 * c.gradient_penalty * gp
        metrics = {
            "disc_loss": data_loss,
            "grad_penalty": gp,
            "logit_ref": jnp.mean(l_ref),
            "logit_agent": jnp.mean(l_agent),
            "prob_ref": jnp.mean(jax.nn.sigmoid(l_ref)),
            "prob_agent": jnp.mean(jax.nn.sigmoid(l_agent)),
            "accuracy": 0.5 * (jnp.mean(l_ref > 0) + jnp.mean(l_agent < 0)),
        }
        return total, metrics

    # ------------------------------------------------------------------ Hook
    def init(self, key: jax.Array, env=None) -> AMPState:
        c = self.config
        env_size = getattr(env, "amp_observation_size", None)
        if env_size is not None and int(env_size) != self.observation_size:
            raise ValueError(
                f"AMPHook.init: the env's AMP window has {env_size} features but the reference sampler's has "
                f"{self.observation_size} ({self.reference.n} frames); use the same amp_frames for both"
            )
        windows = self.reference.windows
        stats = rl.running_stats_update(rl.running_stats_init((self.observation_size,)), windows)
        mean = stats.mean
        std = jnp.maximum(jnp.sqrt(stats.var), c.norm_min_std)
        params = self.net.init(key, jnp.zeros((1, self.observation_size), jnp.float32))
        return AMPState(
            params=params,
            opt_state=self.optimizer.init(params),
            buffer=jnp.zeros((c.buffer_size, self.observation_size), jnp.float32),
            buffer_fill=jnp.zeros((), jnp.int32),
            buffer_pos=jnp.zeros((), jnp.int32),
            mean=mean,
            std=std,
            norm_stats=stats,
            reference=self.reference,
            steps=jnp.zeros((), jnp.int32),
        )

    def _window(self, info: dict, fn: str) -> jax.Array:
        key = self.config.obs_key
        if key not in info:
            raise KeyError(
                f"AMPHook.{fn}: the env's step info has no {key!r} (AMP window); got keys {sorted(info)}. "
                "Use jaxprior.stride.task_env.HumanoidTaskEnv or set AMPConfig.obs_key."
            )
        return self._check(info[key], fn)

    def reward(self, state: AMPState, carry, step: StepData):
        c = self.config
        x = jax.lax.stop_gradient(self._window(step.info, "reward"))
        logits = self.logits(state, x)
        r_style = style_reward(logits, c)
        reward = (c.task_weight - 1.0) * step.reward + c.style_weight * r_style
        metrics = {"style_reward": r_style, "task_reward": step.reward, "prob_agent_rollout": jax.nn.sigmoid(logits)}
        return carry, reward, metrics

    def update(self, state: AMPState, batch: StepData, key: jax.Array):
        c = self.config
        fresh = self._window(batch.info, "update")
        fresh = fresh.reshape((-1, self.observation_size))
        n_fresh = fresh.shape[0]
        n_replay = int(round(c.replay_fraction * c.batch_size))
        k_steps, k_insert, k_norm = jax.random.split(key, 3)

        def sgd(carry, k):
            params, opt_state = carry
            k_ref, k_fresh, k_rep = jax.random.split(k, 3)
            ref = state.reference.sample(k_ref, c.batch_size)
            agent = fresh[jax.random.randint(k_fresh, (c.batch_size,), 0, n_fresh)]
            if n_replay > 0:
                rows = jax.random.randint(k_rep, (n_replay,), 0, jnp.maximum(state.buffer_fill, 1))
                replay = state.buffer[rows]
                mixed = jnp.concatenate([replay, agent[n_replay:]], axis=0)
                agent = jnp.where(state.buffer_fill > 0, mixed, agent)
            (_, m), grads = jax.value_and_grad(self.loss, has_aux=True)(params, state, ref, agent)
            updates, opt_state = self.optimizer.update(grads, opt_state, params)
            m["disc_grad_norm"] = optax.tree.norm(grads)
            names[:] = sorted(m)  # one metric vector per step (one write instead of one per metric)
            return (optax.apply_updates(params, updates), opt_state), jnp.stack([m[k] for k in names])

        names: list[str] = []
        (params, opt_state), stacked = jax.lax.scan(
            sgd, (state.params, state.opt_state), jax.random.split(k_steps, c.disc_steps)
        )
        metrics = {k: stacked[:, i] for i, k in enumerate(names)}
        n_insert = min(n_fresh, c.buffer_size)
        if n_insert < n_fresh:
            rows = jax.random.permutation(k_insert, n_fresh)[:n_insert]
            new_rows = fresh[rows]
        else:
            new_rows = fresh
        idx = (state.buffer_pos + jnp.arange(n_insert)) % c.buffer_size
        buffer = state.buffer.at[idx].set(new_rows)
        new_state = state.replace(
            params=params,
            opt_state=opt_state,
            buffer=buffer,
            buffer_fill=jnp.minimum(state.buffer_fill + n_insert, c.buffer_size),
            buffer_pos=(state.buffer_pos + n_insert) % c.buffer_size,
            steps=state.steps + c.disc_steps,
        )
        if c.normalizer == "running":  # pooled agent + reference statistics, for the next iteration
            pooled = jnp.concatenate([fresh, state.reference.sample(k_norm, n_fresh)], axis=0)
            stats = rl.running_stats_update(state.norm_stats, pooled)
            new_state = new_state.replace(norm_stats=stats, mean=stats.mean,
                                          std=jnp.maximum(jnp.sqrt(stats.var), c.norm_min_std))
        metrics = jax.tree.map(jnp.mean, metrics)
        metrics["buffer_fill"] = new_state.buffer_fill.astype(jnp.float32)
        return new_state, metrics
