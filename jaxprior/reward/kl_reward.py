"""KL rewards of the expert priors (thesis Eq. 2.6, 2.8, 2.9) and expert/novice separation.

Thesis: R_D = 1 − KL(p_ND(z_D) ‖ q_D(z)) and R_S = 1 − KL(p_NI(z_I) ‖ q_I(z)), where q is the posterior
of the current window (dynamics) or current safety vector (infractions) under the frozen priors of
:mod:`jaxprior.reward.models`, and p_N* is "the expert distribution". Definitions made concrete here:

* **Expert distribution p_N** (both priors): the diagonal Gaussian moment-matched to the mixture of
  the posteriors of *all training-expert inputs* (every 32-step window, every step's safety vector):
  mean m = mean_i μ_i and variance v = mean_i σ_i² + mean_i (μ_i − m)² (law of total variance). It is
  the single Gaussian closest in KL(mixture ‖ ·) to the aggregate expert posterior, so it describes where
  expert inputs land in latent space, including their spread across sessions.
* **KL** is the closed form for diagonal Gaussians, summed over latent dimensions::

      KL(N(m, v) ‖ N(μ, σ²)) = ½ Σ_d [ log σ_d² − log v_d + (v_d + (m_d − μ_d)²) / σ_d² − 1 ]

  in the thesis' direction, expert first.
* **Bounded reward.** KL is unbounded (a novice window can be hundreds of nats away), and a reward of
  that scale would swamp the task reward R_G ∈ (−∞, 1] of Eq. 2.7. We use::

      R = 1 − min(KL / κ, c),    c = 2,   so R ∈ [−1, 1]

  κ is the 95th percentile of KL(p_N ‖ q_i) over the training-expert inputs (floored at
  ``kappa_floor`` = 0.05 nats, used when experts are indistinguishable, e.g. all-zero safety vectors):
  95 % of expert inputs earn R ≥ 0, an input as typical as the average expert earns R close to 1, and
  anything more than 3κ from the expert distribution gets the floor −1. Dividing by κ makes R_D and R_S
  commensurate although the two latents have different dimensions and spreads (deviation from the
  literal "1 − KL", which has no scale; named here and in the configs).

:func:`reward_step` keeps per-world windows (the PPO hook's carry): the last 32 dynamic feature values
(edge-padded with the first value of an episode until 32 steps exist) and the last W counter increments
(zeros before the episode start), so that the hook inside the jitted rollout sees exactly what the
priors were trained on. :func:`predict_score` aggregates the per-step rewards of a recorded session into
a learned session score (:func:`session_score`); :func:`evaluate_separation` measures how well that
separates expert from novice sessions (ROC AUC, Mann-Whitney form, ties counted one half; Spearman
correlation with the Table 2.2 score; stratified bootstrap confidence intervals).

**Session score** (the thesis predicts a trainee's score from the per-step terms but prints no
aggregation rule; both of ours are named by ``aggregate``):

* ``"total"`` (default): Σ_t (R_t − 1) ≤ 0, the summed shortfall of every step from the best reward.
  Table 2.2's score is a *sum* of per-infraction penalties over the session (0 when clean, lower with
  every infraction), so its learned counterpart sums per-step penalties too; it also grows (more
  negative) with the length of a non-expert-like session.
* ``"mean"``: the mean R_t, a per-step rate independent of session length (the only rule before
  2026-12-17; it is still reported beside the total in every separation file).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxprior.core import config as cfglib
from jaxprior.core.config import field
from jaxprior.reward import models
from jaxprior.reward.dataset import Dataset, ExpertSplit, Session
from jaxprior.reward.models import DynamicsVAEConfig, InfractionVAEConfig, PriorFileError
from jaxprior.reward.stats import bootstrap_ci, roc_auc, spearman

__all__ = [
    "RewardConfig",
    "ExpertPrior",
    "RewardWindows",
    "gaussian_kl",
    "moment_match",
    "kl_to_reward",
    "build_expert_prior",
    "fit_expert_prior",
    "dynamic_kl",
    "safety_kl",
    "dynamic_reward",
    "safety_reward",
    "init_reward_windows",
    "reward_step",
    "features_from_info",
    "increments_from_info",
    "session_rewards",
    "session_score",
    "predict_score",
    "evaluate_separation",
    "save_prior",
    "prior_calibration",
    "prior_frames_per_step",
    "load_prior",
]


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """How KL divergences become bounded rewards (module docstring)."""

    kappa_quantile: float = field(0.95, doc="Quantile of the training-expert KLs used as the scale κ.", low=0.5, high=1.0)
    kappa_floor: float = field(0.05, doc="Smallest κ in nats (when expert KLs are all ~0).", low=1e-6)
    clip: float = field(2.0, doc="c in R = 1 − min(KL/κ, c); rewards lie in [1 − c, 1].", low=0.0)
    form: str = field("bounded", doc="bounded: R = 1 − min(KL/κ, c); literal: R = 1 − KL, Eq. 2.8/2.9 as printed.",
                      choices=("bounded", "literal"))

    def __post_init__(self):
        cfglib.validate(self)


@struct.dataclass
class ExpertPrior:
    """Frozen priors, their normalisers (inside ``dynamics``) and the expert distributions, as one pytree.

    ``dynamics`` = ``{"net", "norm_mean", "norm_scale"}`` and ``infraction`` = ``{"net"}`` are the params
    of :func:`models.train_dynamics_vae` / :func:`models.train_infraction_vae`; ``dyn_mean``/``dyn_logvar``
    (and ``inf_*``) describe p_ND (p_NI); ``*_kappa`` are the reward scales κ.
    """

    dynamics: Any
    infraction: Any
    dyn_mean: jax.Array
    dyn_logvar: jax.Array
    dyn_kappa: jax.Array
    inf_mean: jax.Array
    inf_logvar: jax.Array
    inf_kappa: jax.Array
    dyn_config: DynamicsVAEConfig = struct.field(pytree_node=False, default=DynamicsVAEConfig())
    inf_config: InfractionVAEConfig = struct.field(pytree_node=False, default=InfractionVAEConfig())
    reward_config: RewardConfig = struct.field(pytree_node=False, default=RewardConfig())


# ----------------------------------------------------------------------------------------------------
# Gaussian algebra
# ----------------------------------------------------------------------------------------------------


def gaussian_kl(mu_p, logvar_p, mu_q, logvar_q) -> jax.Array:
    """KL(N(μ_p, σ_p²) ‖ N(μ_q, σ_q²)) for diagonal Gaussians, summed over the last axis (broadcasts)."""
    var_p = jnp.exp(logvar_p)
    var_q = jnp.exp(logvar_q)
    return 0.5 * jnp.sum(logvar_q - logvar_p + (var_p + (mu_p - mu_q) ** 2) / var_q - 1.0, axis=-1)


def moment_match(mu: np.ndarray, logvar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and log-variance of the Gaussian moment-matched to the equal-weight mixture of N(μ_i, σ_i²)."""
    mu = np.asarray(mu, np.float64)
    var = np.exp(np.asarray(logvar, np.float64))
    m = mu.mean(0)
    v = var.mean(0) + ((mu - m) ** 2).mean(0)
    return m.astype(np.float32), np.log(v).astype(np.float32)


def kl_to_reward(kl: jax.Array, kappa: jax.Array, clip: float, form: str = "bounded") -> jax.Array:
    """R = 1 − min(KL/κ, c) ∈ [1 − c, 1] (module docstring); ``form="literal"``: R = 1 − KL, unscaled and
    unbounded below, as Eq. 2.8 and 2.9 print it (the ``paper-literal`` preset)."""
    if form == "literal":
        return 1.0 - kl
    return 1.0 - jnp.minimum(kl / kappa, clip)


# ----------------------------------------------------------------------------------------------------
# Rewards (pure, jit-able)
# ----------------------------------------------------------------------------------------------------


def dynamic_kl(prior: ExpertPrior, window: jax.Array) -> jax.Array:
    """KL(p_ND ‖ q_D(z | window)) for raw-unit windows ``(B, 32, 3)``: ``(B,)``."""
    mu, logvar = models.dynamics_posterior(prior.dynamics, prior.dyn_config, window)
    return gaussian_kl(prior.dyn_mean, prior.dyn_logvar, mu, logvar)


def safety_kl(prior: ExpertPrior, safety: jax.Array) -> jax.Array:
    """KL(p_NI ‖ q_I(z | K_t)) for safety vectors ``(B, 5)``: ``(B,)``."""
    mu, logvar = models.infraction_posterior(prior.infraction, prior.inf_config, safety)
    return gaussian_kl(prior.inf_mean, prior.inf_logvar, mu, logvar)


def dynamic_reward(prior: ExpertPrior, window: jax.Array) -> jax.Array:
    """R_D of Eq. 2.8, bounded: ``(B,)`` in [1 − c, 1]."""
    return kl_to_reward(dynamic_kl(prior, window), prior.dyn_kappa, prior.reward_config.clip, prior.reward_config.form)


def safety_reward(prior: ExpertPrior, safety: jax.Array) -> jax.Array:
    """R_S of Eq. 2.9, bounded: ``(B,)`` in [1 − c, 1]. ``safety`` as :func:`models.safety_inputs` makes it."""
    return kl_to_reward(safety_kl(prior, safety), prior.inf_kappa, prior.reward_config.clip, prior.reward_config.form)


def _batched(fn, prior: ExpertPrior, x: np.ndarray, batch: int) -> Any:
    """``fn(prior, x)`` over chunks of at most ``batch`` rows on the host.

    Every chunk is padded (repeating its last row) to a power of two, so sessions of many lengths share
    a handful of compiled shapes.
    """
    x = np.asarray(x, np.float32)
    jfn = jax.jit(fn)
    out = []
    for start in range(0, len(x), batch):
        chunk = x[start : start + batch]
        n = len(chunk)
        size = min(batch, 1 << max(0, (n - 1).bit_length()))
        if size > n:
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], size - n, axis=0)])
        out.append(jax.tree.map(lambda a: np.asarray(a)[:n], jfn(prior, chunk)))
    return jax.tree.map(lambda *a: np.concatenate(a), *out)


def build_expert_prior(
    dynamics_params: Mapping[str, Any],
    infraction_params: Mapping[str, Any],
    expert_windows: np.ndarray,
    expert_safety: np.ndarray,
    *,
    dyn_config: DynamicsVAEConfig = DynamicsVAEConfig(),
    inf_config: InfractionVAEConfig = InfractionVAEConfig(),
    reward_config: RewardConfig = RewardConfig(),
    batch: int = 4096,
) -> ExpertPrior:
    """Bundles trained priors with the expert distributions p_ND, p_NI and the scales κ.

    ``expert_windows``: raw-unit input windows ``(N, 32, 3)`` of the training experts (the ``inputs``
    of :func:`models.make_windows`); ``expert_safety``: their safety vectors ``(M, 5)``.
    """
    expert_windows = np.asarray(expert_windows, np.float32)
    expert_safety = np.asarray(expert_safety, np.float32)
    if expert_windows.ndim != 3 or expert_windows.shape[1:] != (dyn_config.window, len(dyn_config.features)):
        raise ValueError(
            f"build_expert_prior: expert_windows must be (N, {dyn_config.window}, {len(dyn_config.features)}), "
            f"got {expert_windows.shape}"
        )
    if expert_safety.ndim != 2 or expert_safety.shape[1] != len(inf_config.inputs):
        raise ValueError(
            f"build_expert_prior: expert_safety must be (M, {len(inf_config.inputs)}), got {expert_safety.shape}"
        )
    if len(expert_windows) == 0 or len(expert_safety) == 0:
        raise ValueError("build_expert_prior: expert_windows and expert_safety need at least one row each")
    dyn = jax.tree.map(jnp.asarray, dict(dynamics_params))
    inf = jax.tree.map(jnp.asarray, dict(infraction_params))
    provisional = ExpertPrior(
        dynamics=dyn, infraction=inf,
        dyn_mean=jnp.zeros(dyn_config.latent_dim), dyn_logvar=jnp.zeros(dyn_config.latent_dim), dyn_kappa=jnp.ones(()),
        inf_mean=jnp.zeros(inf_config.latent_dim), inf_logvar=jnp.zeros(inf_config.latent_dim), inf_kappa=jnp.ones(()),
        dyn_config=dyn_config, inf_config=inf_config, reward_config=reward_config,
    )

    def dyn_post(p, x):
        return models.dynamics_posterior(p.dynamics, p.dyn_config, x)

    def inf_post(p, x):
        return models.infraction_posterior(p.infraction, p.inf_config, x)

    d_mu, d_lv = _batched(dyn_post, provisional, expert_windows, batch)
    i_mu, i_lv = _batched(inf_post, provisional, expert_safety, batch)
    dm, dlv = moment_match(d_mu, d_lv)
    im, ilv = moment_match(i_mu, i_lv)
    d_kl = np.asarray(gaussian_kl(dm, dlv, d_mu, d_lv))
    i_kl = np.asarray(gaussian_kl(im, ilv, i_mu, i_lv))

    def kappa(kls):
        return np.float32(max(float(np.quantile(kls, reward_config.kappa_quantile)), reward_config.kappa_floor))

    return provisional.replace(
        dyn_mean=jnp.asarray(dm), dyn_logvar=jnp.asarray(dlv), dyn_kappa=jnp.asarray(kappa(d_kl)),
        inf_mean=jnp.asarray(im), inf_logvar=jnp.asarray(ilv), inf_kappa=jnp.asarray(kappa(i_kl)),
    )


def fit_expert_prior(
    dataset: Dataset,
    split: ExpertSplit,
    *,
    key: jax.Array,
    epochs: int,
    batch_size: int = 8,
    lr: float = 1e-4,
    stride: int = 1,
    dyn_config: DynamicsVAEConfig = DynamicsVAEConfig(),
    inf_config: InfractionVAEConfig = InfractionVAEConfig(),
    reward_config: RewardConfig = RewardConfig(),
) -> tuple[ExpertPrior, dict[str, dict[str, np.ndarray]]]:
    """The whole §2.2.5 recipe: train both priors on ``split.train`` experts (held-out losses on
    ``split.heldout`` when there are any) and bundle them with the expert distributions.

    ``stride`` subsamples the training windows (1 = every window, as the thesis). Returns
    ``(prior, {"dynamics": history, "infraction": history})``.
    """
    if not split.train:
        raise ValueError("fit_expert_prior: split.train lists no expert session")

    def windows(ids, step):
        # a session shorter than one window and its target (at a slow agent rate, Session.at_rate) has none
        long = [i for i in ids if dataset[i].steps > dyn_config.window]
        if not long:
            raise ValueError(f"fit_expert_prior: no session of {list(ids)} has more than one {dyn_config.window}-step "
                             f"window (they have {[dataset[i].steps for i in ids]} steps)")
        pairs = [models.make_windows(dataset[i], dyn_config.window, features=dyn_config.features, stride=step) for i in long]
        return np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])

    def safety(ids):
        return np.concatenate([
            models.safety_inputs(dataset[i], inf_config.mode, inf_config.window, inputs=inf_config.inputs) for i in ids
        ])

    train_w, train_s = windows(split.train, stride), safety(split.train)
    held_w = windows(split.heldout, stride) if split.heldout else None
    held_s = safety(split.heldout) if split.heldout else None
    k_dyn, k_inf = jax.random.split(key)
    dyn, dyn_hist = models.train_dynamics_vae(
        train_w, key=k_dyn, epochs=epochs, batch_size=batch_size, lr=lr, config=dyn_config, heldout=held_w
    )
    inf, inf_hist = models.train_infraction_vae(
        train_s, key=k_inf, epochs=epochs, batch_size=batch_size, lr=lr, config=inf_config, heldout=held_s
    )
    prior = build_expert_prior(
        dyn, inf, train_w[0], train_s, dyn_config=dyn_config, inf_config=inf_config, reward_config=reward_config
    )
    return prior, {"dynamics": dyn_hist, "infraction": inf_hist}


# ----------------------------------------------------------------------------------------------------
# Per-world windows for the PPO hook (pure, jit-able)
# ----------------------------------------------------------------------------------------------------


@struct.dataclass
class RewardWindows:
    """Per-world carry: recent dynamic features, recent counter increments, cumulative counts, step count."""

    dynamics: jax.Array  # (B, window, F) raw units, oldest first
    increments: jax.Array  # (B, W, 5) last W per-step safety increments, oldest first
    cumulative: jax.Array  # (B, 5) counts since the episode start
    steps: jax.Array  # (B,) int32 steps of the current episode already pushed


def init_reward_windows(prior: ExpertPrior, num_envs: int) -> RewardWindows:
    """Empty windows; the first :func:`reward_step` of each episode fills the dynamics window."""
    dc, ic = prior.dyn_config, prior.inf_config
    return RewardWindows(
        dynamics=jnp.zeros((num_envs, dc.window, len(dc.features)), jnp.float32),
        increments=jnp.zeros((num_envs, ic.window, len(ic.inputs)), jnp.float32),
        cumulative=jnp.zeros((num_envs, len(ic.inputs)), jnp.float32),
        steps=jnp.zeros((num_envs,), jnp.int32),
    )


def _current_safety(prior: ExpertPrior, w: RewardWindows) -> jax.Array:
    mode = prior.inf_config.mode
    if mode == "window":
        return jnp.sum(w.increments, axis=1)
    if mode == "cumulative":
        return w.cumulative
    return w.increments[:, -1]


def reward_step(
    prior: ExpertPrior,
    windows: RewardWindows,
    features: jax.Array,
    increments: jax.Array,
    done: jax.Array,
) -> tuple[RewardWindows, jax.Array, jax.Array, dict[str, jax.Array]]:
    """Pushes this step's features ``(B, F)`` and counter increments ``(B, 5)``, returns the rewards.

    Returns ``(windows, R_D (B,), R_S (B,), {"dynamic_kl", "safety_kl"})``. A world whose ``done`` is
    true starts its next call as a new episode (windows refilled), so auto-reset worlds never mix
    episodes. In the first 31 steps of an episode the dynamics window is padded with the episode's first
    value (the priors saw only full windows; a constant history is the neutral completion).
    """
    features = jnp.asarray(features, jnp.float32)
    increments = jnp.asarray(increments, jnp.float32)
    b, f = windows.dynamics.shape[0], windows.dynamics.shape[2]
    if features.shape != (b, f) or increments.shape != (b, windows.increments.shape[2]) or jnp.shape(done) != (b,):
        raise ValueError(
            f"reward_step: expected features ({b}, {f}), increments ({b}, {windows.increments.shape[2]}) and done "
            f"({b},); got {features.shape}, {increments.shape}, {jnp.shape(done)}"
        )
    fresh = (windows.steps == 0)[:, None, None]
    shifted = jnp.concatenate([windows.dynamics[:, 1:], features[:, None]], axis=1)
    dynamics = jnp.where(fresh, jnp.broadcast_to(features[:, None], windows.dynamics.shape), shifted)
    old_inc = jnp.where(fresh, 0.0, windows.increments)
    inc = jnp.concatenate([old_inc[:, 1:], increments[:, None]], axis=1)
    cumulative = jnp.where(fresh[:, :, 0], 0.0, windows.cumulative) + increments
    pushed = RewardWindows(dynamics, inc, cumulative, windows.steps + 1)
    d_kl = dynamic_kl(prior, dynamics)
    s_kl = safety_kl(prior, _current_safety(prior, pushed))
    r_d = kl_to_reward(d_kl, prior.dyn_kappa, prior.reward_config.clip, prior.reward_config.form)
    r_s = kl_to_reward(s_kl, prior.inf_kappa, prior.reward_config.clip, prior.reward_config.form)
    out = pushed.replace(steps=jnp.where(jnp.asarray(done, bool), 0, pushed.steps))
    return out, r_d, r_s, {"dynamic_kl": d_kl, "safety_kl": s_kl}


def _stack_info(info: Mapping[str, jax.Array], names: Sequence[str], what: str) -> jax.Array:
    missing = [n for n in names if n not in info]
    if missing:
        raise KeyError(f"{what}: env info has no key {missing[0]!r} (needed {list(names)}; info has {sorted(info)})")
    return jnp.stack([jnp.asarray(info[n], jnp.float32) for n in names], axis=-1)


def features_from_info(prior: ExpertPrior, info: Mapping[str, jax.Array]) -> jax.Array:
    """``(B, F)`` dynamic features of the prior, read from the excavator env's per-step info."""
    return _stack_info(info, prior.dyn_config.features, "features_from_info")


def increments_from_info(prior: ExpertPrior, info: Mapping[str, jax.Array]) -> jax.Array:
    """``(B, 5)`` per-step counter increments of the safety inputs, read from the env's per-step info."""
    return _stack_info(info, prior.inf_config.inputs, "increments_from_info")


# ----------------------------------------------------------------------------------------------------
# Session-level score prediction and separation
# ----------------------------------------------------------------------------------------------------

SCORE_KINDS = ("combined", "dynamic", "safety")
#: How per-step rewards become a session score (module docstring).
SCORE_AGGREGATES = ("total", "mean")


def session_rewards(prior: ExpertPrior, session: Session, batch: int = 1024) -> dict[str, np.ndarray]:
    """Per-step rewards over a recorded session: ``dynamic`` for each full window (steps − 31 values)
    and ``safety`` for every step, with the prior's safety mode.

    A session shorter than one window (possible at a slow agent rate, :meth:`~jaxprior.reward.dataset.
    Session.at_rate`) gets one ``dynamic`` value: its rows padded in front with the first row, as the PPO
    hook pads an episode's first steps (:func:`reward_step`)."""
    x = session.features(prior.dyn_config.features)
    if len(x) < prior.dyn_config.window:
        x = np.concatenate([np.repeat(x[:1], prior.dyn_config.window - len(x), axis=0), x])
    windows = models.sliding_windows(x, prior.dyn_config.window)
    safety = models.safety_inputs(session, prior.inf_config.mode, prior.inf_config.window, inputs=prior.inf_config.inputs)
    return {
        "dynamic": _batched(dynamic_reward, prior, windows, batch),
        "safety": _batched(safety_reward, prior, safety, batch),
    }


def session_score(rewards: Mapping[str, np.ndarray], aggregate: str = "total") -> dict[str, float]:
    """Learned scores of one session from its per-step rewards (:func:`session_rewards`).

    ``aggregate="total"``: Σ_t (R_t − 1) of each term (≤ 0, 0 = every step as expert-like as it gets);
    ``"mean"``: the mean R_t (in [1 − c, 1]). ``combined`` is the average of the dynamic and the safety
    score. Higher = more expert-like either way.
    """
    if aggregate not in SCORE_AGGREGATES:
        raise ValueError(f"session_score: aggregate {aggregate!r} not in {SCORE_AGGREGATES}")
    d = np.asarray(rewards["dynamic"], np.float64)
    s = np.asarray(rewards["safety"], np.float64)
    if aggregate == "total":
        dv, sv = float(np.sum(d - 1.0)), float(np.sum(s - 1.0))
    else:
        dv, sv = float(np.mean(d)), float(np.mean(s))
    return {"dynamic": dv, "safety": sv, "combined": 0.5 * (dv + sv)}


def predict_score(prior: ExpertPrior, session: Session, kind: str = "combined", aggregate: str = "total") -> float:
    """Learned score of a session: ``kind`` ``"dynamic"``, ``"safety"`` or ``"combined"`` (the average of
    both) under ``aggregate`` (:func:`session_score`). Higher = more expert-like."""
    if kind not in SCORE_KINDS:
        raise ValueError(f"predict_score: kind {kind!r} not in {SCORE_KINDS}")
    return session_score(session_rewards(prior, session), aggregate)[kind]


def _separation_stats(values: Mapping[str, np.ndarray], labels: np.ndarray, true_scores: np.ndarray,
                      bootstrap: int, seed: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for kind in SCORE_KINDS:
        v = values[kind]
        suffix = "" if kind == "combined" else f"_{kind}"
        out[f"roc_auc{suffix}"] = roc_auc(v, labels)
        out[f"spearman{suffix}"] = spearman(v, true_scores)
        out[f"mean_expert{suffix}"] = float(v[labels].mean())
        out[f"mean_novice{suffix}"] = float(v[~labels].mean())
        if bootstrap:
            pos, neg = v[labels], v[~labels]
            out[f"roc_auc{suffix}_ci"] = bootstrap_ci(
                lambda p, q: roc_auc(np.r_[p, q], np.r_[np.ones(len(p), bool), np.zeros(len(q), bool)]),
                pos, neg, n=bootstrap, seed=seed)
            out[f"spearman{suffix}_ci"] = bootstrap_ci(
                lambda idx: spearman(v[idx], true_scores[idx]), np.arange(len(v)), n=bootstrap, seed=seed)
    return out


def evaluate_separation(prior: ExpertPrior, dataset: Dataset, ids: Sequence[str] | None = None, *,
                        aggregate: str = "total", bootstrap: int = 0, seed: int = 0) -> dict[str, Any]:
    """How well the learned session scores separate expert from novice sessions among ``ids`` (default: all).

    Returns, for ``aggregate`` (:func:`session_score`): ``roc_auc`` (combined score), ``roc_auc_dynamic``,
    ``roc_auc_safety``, ``spearman*`` (rank correlation of each score with the Table 2.2 score), class
    sizes ``n_expert``/``n_novice``, class means, and with ``bootstrap`` > 0 resamples the 95 % intervals
    ``roc_auc*_ci`` (experts and novices resampled separately) and ``spearman*_ci`` (sessions resampled);
    ``by_aggregate`` = the same statistics under every aggregate; ``predicted`` = {session id: {kind:
    score}} under ``aggregate``. Label: expert (score > -25) is the positive class.
    """
    if aggregate not in SCORE_AGGREGATES:
        raise ValueError(f"evaluate_separation: aggregate {aggregate!r} not in {SCORE_AGGREGATES}")
    ids = tuple(dataset.ids if ids is None else ids)
    scores = {agg: {} for agg in SCORE_AGGREGATES}
    for sid in ids:
        r = session_rewards(prior, dataset[sid])
        for agg in SCORE_AGGREGATES:
            scores[agg][sid] = session_score(r, agg)
    labels = np.array([dataset.index[i].expert for i in ids], bool)
    true_scores = np.array([dataset.index[i].score for i in ids], np.float64)
    by_aggregate = {
        agg: _separation_stats({k: np.array([scores[agg][i][k] for i in ids]) for k in SCORE_KINDS}, labels,
                               true_scores, bootstrap, seed)
        for agg in SCORE_AGGREGATES
    }
    out: dict[str, Any] = {"n_expert": int(labels.sum()), "n_novice": int((~labels).sum()), "aggregate": aggregate}
    out.update(by_aggregate[aggregate])
    out["by_aggregate"] = by_aggregate
    out["predicted"] = scores[aggregate]
    return out


# ----------------------------------------------------------------------------------------------------
# Saving / loading
# ----------------------------------------------------------------------------------------------------

_EXPERT_KEYS = ("dyn_mean", "dyn_logvar", "dyn_kappa", "inf_mean", "inf_logvar", "inf_kappa")


def save_prior(path: str | Path, prior: ExpertPrior, *, calibration: str | None = None, frames_per_step: int = 1) -> Path:
    """Writes the whole :class:`ExpertPrior` (params, normalisers, expert distributions, configs) to one file.

    ``calibration`` names the operator population the experts came from (``thesis`` / ``uncalibrated``, see
    :mod:`jaxprior.reward.operators`); ``None`` for sessions that were not simulated (or not known). It is
    read back by :func:`prior_calibration`, so a prior is never silently used on another population.
    ``frames_per_step`` is the agent rate of the sessions it was fitted on (:meth:`~jaxprior.reward.dataset.
    Session.at_rate`; 1 = every 60 Hz row), read back by :func:`prior_frames_per_step`."""
    tree = {
        "dynamics": prior.dynamics,
        "infraction": prior.infraction,
        "expert": {k: getattr(prior, k) for k in _EXPERT_KEYS},
    }
    meta = {
        "kind": "ExpertPrior",
        "dyn_config": cfglib.to_dict(prior.dyn_config),
        "inf_config": cfglib.to_dict(prior.inf_config),
        "reward_config": cfglib.to_dict(prior.reward_config),
        "calibration": calibration,
        "frames_per_step": int(frames_per_step),
    }
    return models.save_params(path, tree, meta)


def prior_calibration(path: str | Path) -> str | None:
    """The operator calibration a file of :func:`save_prior` was fitted on (``None``: not recorded or unknown)."""
    _, meta = models.load_params(Path(path))
    return meta.get("calibration")


def prior_frames_per_step(path: str | Path) -> int:
    """The 60 Hz frames per row of the sessions a file of :func:`save_prior` was fitted on (1 when not recorded:
    files written before the option existed were fitted on every row)."""
    _, meta = models.load_params(Path(path))
    return int(meta.get("frames_per_step", 1))


def _check_like(path: Path, what: str, got: Any, expected: Any) -> None:
    """Raises if ``got`` does not have the tree structure and leaf shapes of ``expected``."""
    got_leaves, got_def = jax.tree_util.tree_flatten_with_path(got)
    exp_leaves, exp_def = jax.tree_util.tree_flatten_with_path(expected)
    if got_def != exp_def:
        raise PriorFileError(f"{path}: {what} params do not have the layout its stored config implies")
    for (p, a), (_, b) in zip(got_leaves, exp_leaves):
        if tuple(np.shape(a)) != tuple(np.shape(b)):
            raise PriorFileError(
                f"{path}: {what} param {jax.tree_util.keystr(p)} has shape {np.shape(a)}, its config implies {np.shape(b)}"
            )


def load_prior(path: str | Path) -> ExpertPrior:
    """Reads a file of :func:`save_prior`; :class:`PriorFileError` naming the path if missing or damaged."""
    path = Path(path)
    tree, meta = models.load_params(path)
    if meta.get("kind") != "ExpertPrior" or not {"dynamics", "infraction", "expert"} <= set(tree):
        raise PriorFileError(f"{path}: not an ExpertPrior file (kind {meta.get('kind')!r}, entries {sorted(tree)})")
    try:
        dyn_config = cfglib.from_dict(DynamicsVAEConfig, meta["dyn_config"])
        inf_config = cfglib.from_dict(InfractionVAEConfig, meta["inf_config"])
        reward_config = cfglib.from_dict(RewardConfig, meta["reward_config"])
    except (KeyError, ValueError, TypeError) as err:
        raise PriorFileError(f"{path}: stored configs cannot be read ({err})") from err
    key = jax.random.PRNGKey(0)
    window = jnp.zeros((1, dyn_config.window, len(dyn_config.features)))
    dyn_net = jax.eval_shape(lambda: models.DynamicsVAE(dyn_config).init(key, window, key)["params"])
    inf_net = jax.eval_shape(
        lambda: models.InfractionVAE(inf_config).init(key, jnp.zeros((1, len(inf_config.inputs))), key)["params"]
    )
    nf = len(dyn_config.features)
    _check_like(path, "dynamics", tree["dynamics"], {"net": dyn_net, "norm_mean": np.zeros(nf), "norm_scale": np.zeros(nf)})
    _check_like(path, "infraction", tree["infraction"], {"net": inf_net})
    expert = tree["expert"]
    shapes = {
        "dyn_mean": (dyn_config.latent_dim,), "dyn_logvar": (dyn_config.latent_dim,), "dyn_kappa": (),
        "inf_mean": (inf_config.latent_dim,), "inf_logvar": (inf_config.latent_dim,), "inf_kappa": (),
    }
    for k, shape in shapes.items():
        if k not in expert or tuple(np.shape(expert[k])) != shape:
            raise PriorFileError(f"{path}: expert entry {k!r} missing or not of shape {shape}")
    return ExpertPrior(
        dynamics=jax.tree.map(jnp.asarray, tree["dynamics"]),
        infraction=jax.tree.map(jnp.asarray, tree["infraction"]),
        **{k: jnp.asarray(expert[k]) for k in _EXPERT_KEYS},
        dyn_config=dyn_config, inf_config=inf_config, reward_config=reward_config,
    )
