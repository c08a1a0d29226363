"""Composite Motion (Xu, Shang, Zordan & Karamouzas 2023, "Composite Motion Learning with Task Control", ACM TOG
42(4)): the baseline of thesis Table 4.2 and Fig. 4.5c, on the harness of :mod:`jaxprior.stride.curriculum`.

Composite Motion (CM) differs from AMP (:mod:`jaxprior.stride.amp`) in three ways, all implemented here:

1. **One discriminator per body part.** The AMP window (``amp_frames`` frames of the 62 features of
   :mod:`jaxprior.stride.motion.amp_obs`) is split into body-part subsets (:data:`HUMANOID_PARTS`); part ``p``
   has its own AMP discriminator (:class:`~jaxprior.stride.amp.AMPHook`, same loss, penalty, replay buffer and
   input normaliser as the AMP baseline) that sees only its columns of every frame, trained on reference
   windows of the clip that part imitates (by default every part imitates the behaviour being learnt; the
   ``references`` key names another behaviour per part), and gives its own style reward ``r_p``.
2. **A multi-objective policy update.** The objectives are the parts' style rewards and the task (env)
   reward, ``K = P + 1``. The critic has one value head per objective, GAE runs per objective, each
   objective's advantages are standardised over the iteration's whole batch and combined with the weights
   ``ω`` (normalised to sum 1)::

       Â_k = (A_k − μ_k) / (σ_k + ε),        A = Σ_k ω_k Â_k = Σ_k λ_k (A_k − μ_k),   λ_k = ω_k / (σ_k + ε)

   which is what the clipped surrogate then uses (no second standardisation: the PPO of this method runs
   with ``normalize_advantages = False``). The *adaptive weights* are the ``λ_k``: the weight each
   objective's raw advantage gets is recomputed every iteration from that objective's advantage spread, so
   an objective whose rewards are large or noisy does not drown the others, whatever the reward scales
   (:func:`combine_advantages`; logged as ``amp/weight_<objective>``). The core PPO runs this through its
   multi-objective hook (``Hook.objectives``, :mod:`jaxprior.core.ppo`): :class:`CompositeHook`.
3. **Incremental learning** for a new composite task: the policy trained before is kept frozen as the
   *meta* policy and a new *cooperative* policy is trained that adapts it (:class:`CompositePolicy` with
   ``depth >= 1``): per action dimension the cooperative network outputs its own action mean, raw scale and a
   blend weight ``w ∈ (0, 1)``; the policy's mean and raw scale are ``(1 − w) ⊙ meta + w ⊙ cooperative``.
   This is how the comparison of Table 4.2 initialises CM: the thesis' CM, like STRIDE, adapts a base
   controller trained on Aim + Run ("base policy adaptation", Table 4.2's Base column), so the base is
   trained by CM from scratch (``depth = 0``: one actor, the multi-head critic) and each target starts
   from it as the frozen meta policy plus a fresh cooperative policy (``depth = 1``).

Body parts (per frame; :data:`HUMANOID_PARTS` lists the columns by name):

* ``lower``: root height, root rotation, root linear and angular velocity (the character's global motion,
  which CM's lower-body discriminator holds too), the hip and knee angles and velocities, the feet positions;
* ``upper``: the abdomen, shoulder and elbow angles and velocities, the hands and head positions.

Every one of the 62 features is in exactly one part. On the toy env (``env='toy'``, 2 features per frame:
speed and posture) ``lower`` is the speed and ``upper`` the posture (:data:`TOY_PARTS`).

Deviations from the paper and the thesis
-----------------------------------------
* **Both parts imitate the target behaviour's clip by default.** CM's Aim + Walk pairs an aiming clip
  (upper body) with a walking clip (lower body); our library has no aiming clip (our "aim" is the
  torso-facing task reward of :mod:`jaxprior.stride.task_env`), so each part imitates its subset of the
  behaviour being learnt, the same clip the AMP and STRIDE discriminators see whole. ``references``
  (one behaviour name per part, or empty) makes a part imitate another behaviour.
* **The adaptive weighting rule is our reading.** The paper's full text was not available to us; its
  abstract says the framework "adaptively balances" the objectives, and its public code
  (github.com/xupei0610/CompositeMotion, ``main.py``) standardises each objective's advantages over the
  batch and multiplies them by fixed, user-set weights, which is the rule above (the adaptation is the
  per-iteration ``1 / σ_k``). We use the population standard deviation over the batch.
* **The cooperative policy's blend is our reading too.** CM's public code has no incremental stage; we
  blend mean and raw scale per action dimension, the blend weight starting at ``gate_init`` (0.1: the
  adapted policy starts close to the meta policy), the cooperative actor freshly initialised, the
  critic copied from the base's (same objectives), the observation normaliser carried over (as for
  STRIDE and the fine-tuned MLP). A third behaviour would freeze the whole depth-1 policy as its meta.
* **Discriminators are AMP's (amp.py), not CM's.** CM's code uses a GRU discriminator with a hinge loss,
  an interpolated gradient penalty and rewards clipped to [-1, 1]; each part here uses the discriminator,
  loss and style reward of the AMP baseline (``amp.*`` keys), so that the decomposition and the
  multi-objective update are the only differences from it.
* **Termination.** At a fall every objective's reward is the env's termination reward (CM's code does
  this with its terminate reward), not only the task's.
* **Weights.** ``ω`` defaults to 0.25 per part and 0.5 for the task: AMP's w_task = w_style = 0.5
  (the AMP baseline's weights) with the style half split evenly; CM's Aim + Walk uses 0.2 (aim, upper)
  and 0.3 (walk, lower) and 0.25 + 0.25 for its two goal rewards.
* **Success test inputs.** ``amp/style_reward`` (what :func:`jaxprior.stride.curriculum.success_step`
  reads) is the unweighted mean of the parts' style rewards; the hook is named ``amp`` so that its
  metrics have the keys of the AMP hook's.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxprior.core import config as cfglib
from jaxprior.core import rl
from jaxprior.core.config import field
from jaxprior.core.networks import ACTIVATIONS, MLP, PolicyOutput
from jaxprior.core.ppo import Hook, StepData
from jaxprior.envs import humanoid
from jaxprior.stride.amp import AMPConfig, AMPHook
from jaxprior.stride.motion.amp_obs import AMP_FEATURE_SIZE, AMP_FEATURE_SLICES, ReferenceSampler

__all__ = ["HUMANOID_PARTS", "TOY_PARTS", "PART_LAYOUTS", "CompositeConfig", "CompositeHook", "CompositePolicy",
           "combine_advantages", "part_columns", "part_reference"]


def _humanoid_parts() -> dict[str, tuple[int, ...]]:
    s = AMP_FEATURE_SLICES
    joints_lower = [i for i, n in enumerate(humanoid.JOINT_NAMES) if "hip" in n or "knee" in n]
    joints_upper = [i for i in range(humanoid.NUM_JOINTS) if i not in joints_lower]
    ee = {n: s["key_pos"].start + 3 * i for i, n in enumerate(humanoid.END_EFFECTORS)}

    def cols(names: Sequence[str]) -> list[int]:
        return [c for n in names for c in range(s[n].start, s[n].stop)]

    def joints(idx: Sequence[int]) -> list[int]:
        return [s["joint_pos"].start + i for i in idx] + [s["joint_vel"].start + i for i in idx]

    def points(names: Sequence[str]) -> list[int]:
        return [ee[n] + k for n in names for k in range(3)]

    lower = cols(["root_height", "root_rotation", "root_lin_vel", "root_ang_vel"]) + joints(joints_lower) + \
        points(["right_foot", "left_foot"])
    upper = joints(joints_upper) + points(["right_hand", "left_hand", "head"])
    return {"upper": tuple(sorted(upper)), "lower": tuple(sorted(lower))}


#: Per-frame AMP feature columns of each body part of the humanoid (module docstring); a partition of 0..61.
HUMANOID_PARTS: dict[str, tuple[int, ...]] = _humanoid_parts()
#: The toy env's per-frame style features ``[|v|, z]`` (:class:`jaxprior.stride.toy_env.StyleToyEnv`).
TOY_PARTS: dict[str, tuple[int, ...]] = {"lower": (0,), "upper": (1,)}
#: ``layout name -> (features per frame, parts)``.
PART_LAYOUTS: dict[str, tuple[int, dict[str, tuple[int, ...]]]] = {
    "humanoid": (AMP_FEATURE_SIZE, HUMANOID_PARTS),
    "toy": (2, TOY_PARTS),
}


@dataclasses.dataclass(frozen=True)
class CompositeConfig:
    """Composite Motion's parts, objective weights and cooperative policy (module docstring; method
    ``composite_motion`` of :mod:`jaxprior.stride.curriculum`)."""

    parts: tuple[str, ...] = field(("upper", "lower"), doc="Body parts with a discriminator each (upper, lower).")
    part_weights: tuple[float, ...] = field((0.25, 0.25), doc="ω of each part's style objective, in parts order.",
                                            low=0.0)
    task_weight: float = field(0.5, doc="ω of the task (env) reward objective; all ω are normalised to sum 1.",
                               low=0.0)
    references: tuple[str, ...] = field(
        (), doc="Per part the behaviour whose clip it imitates ('' = the behaviour being learnt); empty: all "
        "parts imitate the behaviour being learnt.")
    gate_init: float = field(0.1, doc="Initial blend weight w of the cooperative policy (incremental stage).",
                             low=1e-4, high=1.0 - 1e-4)

    def __post_init__(self):
        cfglib.validate(self)
        known = sorted(HUMANOID_PARTS)
        if not self.parts:
            raise cfglib.ConfigError(f"CompositeConfig.parts: expected at least one of {known}, got ()")
        for p in self.parts:
            if p not in HUMANOID_PARTS:
                raise cfglib.ConfigError(f"CompositeConfig.parts: expected items of {known}, got {p!r}")
        if len(set(self.parts)) != len(self.parts):
            raise cfglib.ConfigError(f"CompositeConfig.parts: parts must be distinct, got {self.parts}")
        if len(self.part_weights) != len(self.parts):
            raise cfglib.ConfigError(f"CompositeConfig.part_weights: expected one weight per part ({len(self.parts)}: "
                                     f"{self.parts}), got {len(self.part_weights)}")
        if sum(self.part_weights) + self.task_weight <= 0:
            raise cfglib.ConfigError("CompositeConfig: expected part_weights and task_weight with a positive sum, got 0")
        if self.references and len(self.references) != len(self.parts):
            raise cfglib.ConfigError(f"CompositeConfig.references: expected () or one behaviour per part "
                                     f"({len(self.parts)}: {self.parts}), got {len(self.references)}")

    @property
    def weights(self) -> tuple[float, ...]:
        """``ω`` of the ``K = P + 1`` objectives (parts in order, then the task), normalised to sum 1."""
        w = tuple(float(x) for x in self.part_weights) + (float(self.task_weight),)
        total = sum(w)
        return tuple(x / total for x in w)

    @property
    def objective_names(self) -> tuple[str, ...]:
        return tuple(self.parts) + ("task",)


def part_columns(layout: str, part: str, frames: int) -> np.ndarray:
    """Columns of body part ``part`` in an AMP window of ``frames`` frames of ``layout`` (oldest frame first)."""
    if layout not in PART_LAYOUTS:
        raise ValueError(f"part_columns: layout must be one of {sorted(PART_LAYOUTS)}, got {layout!r}")
    size, parts = PART_LAYOUTS[layout]
    if part not in parts:
        raise ValueError(f"part_columns: part must be one of {sorted(parts)}, got {part!r}")
    cols = np.asarray(parts[part], np.int32)
    return np.concatenate([f * size + cols for f in range(int(frames))]).astype(np.int32)


def part_reference(reference: ReferenceSampler, columns: np.ndarray) -> ReferenceSampler:
    """``reference`` restricted to ``columns`` of every window (same clips, same sampling)."""
    return reference.replace(windows=reference.windows[:, np.asarray(columns)])


def combine_advantages(advantages: jax.Array, weights, eps: float = 1e-8) -> tuple[jax.Array, dict]:
    """The multi-objective advantage (module docstring, item 2): ``advantages (..., K)`` standardised per
    objective over all leading axes, then ``Σ_k ω_k Â_k``. Returns ``(combined (...), {"mean", "std",
    "effective_weights"})``, each ``(K,)``; ``effective_weights = ω / (σ + eps)`` are the adaptive weights
    on the raw (centred) advantages."""
    adv = jnp.asarray(advantages)
    w = jnp.asarray(weights, adv.dtype)
    if adv.ndim < 1 or adv.shape[-1] != w.shape[-1]:
        raise ValueError(f"combine_advantages: expected advantages (..., {w.shape[-1]}), got {tuple(adv.shape)}")
    flat = adv.reshape(-1, adv.shape[-1])
    mean = jnp.mean(flat, axis=0)
    std = jnp.sqrt(jnp.mean(jnp.square(flat - mean), axis=0))
    effective = w / (std + eps)
    combined = jnp.sum((adv - mean) * effective, axis=-1)
    return combined, {"mean": mean, "std": std, "effective_weights": effective}


class CompositeHook(Hook):
    """Part discriminators and per-objective rewards of Composite Motion in the compiled PPO loop.

    Args:
      references: ``part -> ReferenceSampler`` of *whole* AMP windows (every part in ``config.parts``); the
        hook restricts each to its part's columns.
      layout: ``"humanoid"`` or ``"toy"`` (:data:`PART_LAYOUTS`).
      amp: the AMP discriminator settings every part uses.
      config: a :class:`CompositeConfig`.

    State: a tuple of :class:`~jaxprior.stride.amp.AMPState`, one per part (in ``config.parts`` order).
    """

    name = "amp"  # the AMP hook's metric keys (amp/style_reward, amp/task_reward): the success test reads them

    def __init__(self, references: Mapping[str, ReferenceSampler], layout: str, amp: AMPConfig = AMPConfig(),
                 config: CompositeConfig = CompositeConfig()):
        if not isinstance(config, CompositeConfig):
            raise TypeError(f"CompositeHook: config must be a CompositeConfig, got {type(config).__name__}")
        missing = [p for p in config.parts if p not in references]
        if missing:
            raise ValueError(f"CompositeHook: no reference for parts {missing}; expected one for each of {config.parts}")
        self.config = config
        self.amp = amp
        self.layout = layout
        size = PART_LAYOUTS[layout][0] if layout in PART_LAYOUTS else None
        self.columns, self.parts = [], []
        for p in config.parts:
            ref = references[p]
            if size is None or ref.observation_size != ref.n * size:
                raise ValueError(f"CompositeHook: the reference of part {p!r} has windows of {ref.observation_size} "
                                 f"features; expected {ref.n} frames of the {layout!r} layout "
                                 f"({sorted(PART_LAYOUTS)})")
            cols = part_columns(layout, p, ref.n)
            self.columns.append(cols)
            self.parts.append(AMPHook(part_reference(ref, cols), amp))
        self.observation_size = references[config.parts[0]].observation_size
        self.objectives = len(config.parts) + 1
        self.weights = config.weights

    # ------------------------------------------------------------------ model
    def part_logits(self, state: tuple, x: jax.Array) -> tuple[jax.Array, ...]:
        """Each part discriminator's logits for whole AMP windows ``x (..., d)`` (each sees only its columns)."""
        x = self._check(x, "part_logits")
        return tuple(h.logits(s, x[..., c]) for h, s, c in zip(self.parts, state, self.columns))

    def part_style_rewards(self, state: tuple, x: jax.Array) -> jax.Array:
        """``(..., P)`` style rewards of the parts for whole windows ``x``."""
        x = self._check(x, "part_style_rewards")
        return jnp.stack([h.style_reward(s, x[..., c]) for h, s, c in zip(self.parts, state, self.columns)], -1)

    def style_reward(self, state: tuple, x: jax.Array) -> jax.Array:
        """The unweighted mean of the parts' style rewards (the success test's and re-evaluation's style)."""
        return jnp.mean(self.part_style_rewards(state, x), axis=-1)

    def _check(self, x, fn: str) -> jax.Array:
        x = jnp.asarray(x, jnp.float32)
        if x.ndim < 1 or x.shape[-1] != self.observation_size:
            raise ValueError(f"CompositeHook.{fn}: expected AMP windows with last dim {self.observation_size}, "
                             f"got shape {tuple(x.shape)}")
        return x

    # ------------------------------------------------------------------ Hook
    def init(self, key: jax.Array, env=None) -> tuple:
        env_size = getattr(env, "amp_observation_size", None)
        if env_size is not None and int(env_size) != self.observation_size:
            raise ValueError(f"CompositeHook.init: the env's AMP window has {env_size} features, the references' "
                             f"{self.observation_size}; use the same amp_frames for both")
        keys = jax.random.split(key, len(self.parts))
        return tuple(h.init(k, None) for h, k in zip(self.parts, keys))

    def _window(self, info: dict, fn: str) -> jax.Array:
        k = self.amp.obs_key
        if k not in info:
            raise KeyError(f"CompositeHook.{fn}: the env's step info has no {k!r} (AMP window); got keys {sorted(info)}")
        return self._check(info[k], fn)

    def reward(self, state: tuple, carry, step: StepData):
        x = jax.lax.stop_gradient(self._window(step.info, "reward"))
        styles = self.part_style_rewards(state, x)  # (N, P)
        objectives = jnp.concatenate([styles, step.reward[..., None]], axis=-1)
        # a fall: every objective gets the env's termination reward (module docstring)
        objectives = jnp.where(step.terminated.astype(bool)[..., None], step.reward[..., None], objectives)
        metrics = {"style_reward": jnp.mean(styles, axis=-1), "task_reward": step.reward}
        metrics.update({f"style_reward_{p}": styles[..., i] for i, p in enumerate(self.config.parts)})
        return carry, objectives, metrics

    def update(self, state: tuple, batch: StepData, key: jax.Array):
        x = self._window(batch.info, "update")
        keys = jax.random.split(key, len(self.parts))
        new, metrics = [], {}
        for p, h, s, c, k in zip(self.config.parts, self.parts, state, self.columns, keys):
            s, m = h.update(s, batch.replace(info={self.amp.obs_key: x[..., c]}), k)
            new.append(s)
            metrics.update({f"{p}/{name}": v for name, v in m.items()})
        return tuple(new), metrics

    def combine_advantages(self, state: tuple, advantages: jax.Array):
        combined, info = combine_advantages(advantages, self.weights)
        metrics = {}
        for i, name in enumerate(self.config.objective_names):
            metrics[f"weight_{name}"] = info["effective_weights"][i]
            metrics[f"adv_std_{name}"] = info["std"][i]
        return combined, metrics


@dataclasses.dataclass(frozen=True)
class CompositePolicy:
    """CM's policy network for :func:`jaxprior.core.ppo.make_train` (the protocol of :mod:`jaxprior.core.networks`).

    ``depth = 0``: one actor MLP (mean and raw scale per action) and a critic MLP with ``objectives`` value
    heads. ``depth = d >= 1``: the actor of a depth ``d - 1`` policy frozen as the meta policy
    (``params["actor"]["meta"]``, :meth:`trainable_mask`) and a cooperative actor (``params["actor"]["coop"]``)
    whose blend weights mix the two (module docstring, item 3). Equal configurations compare and hash equal
    (shared compiled programs).
    """

    action_size: int
    objectives: int
    depth: int = 0
    policy_hidden: tuple[int, ...] = (64, 64)
    value_hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    distribution: Literal["tanh_gaussian", "clipped_gaussian"] = "tanh_gaussian"
    gate_init: float = 0.1
    min_scale: float = 1e-3

    def __post_init__(self):
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"CompositePolicy: activation {self.activation!r} not in {sorted(ACTIVATIONS)}")
        if self.distribution not in ("tanh_gaussian", "clipped_gaussian"):
            raise ValueError(f"CompositePolicy: distribution {self.distribution!r} not in ('tanh_gaussian', "
                             "'clipped_gaussian')")
        if self.depth < 0 or self.objectives < 1 or not 0.0 < self.gate_init < 1.0:
            raise ValueError(f"CompositePolicy: expected depth >= 0, objectives >= 1 and 0 < gate_init < 1, got "
                             f"{self.depth}, {self.objectives}, {self.gate_init}")

    @property
    def _actor(self) -> MLP:
        return MLP(tuple(self.policy_hidden), 2 * self.action_size, self.activation, out_scale=0.01)

    @property
    def _coop(self) -> MLP:
        return MLP(tuple(self.policy_hidden), 3 * self.action_size, self.activation, out_scale=0.01)

    @property
    def _critic(self) -> MLP:
        return MLP(tuple(self.value_hidden), self.objectives, self.activation, out_scale=1.0)

    def _init_actor(self, key, dummy, depth: int):
        if depth == 0:
            return self._actor.init(key, dummy)
        k_meta, k_coop = jax.random.split(key)
        return {"meta": self._init_actor(k_meta, dummy, depth - 1), "coop": self._coop.init(k_coop, dummy)}

    def init(self, key: jax.Array, observation_size: int) -> dict:
        ka, kc = jax.random.split(key)
        dummy = jnp.zeros((1, observation_size), jnp.float32)
        return {"actor": self._init_actor(ka, dummy, self.depth), "critic": self._critic.init(kc, dummy)}

    def grow(self, params: dict, key: jax.Array, observation_size: int) -> dict:
        """Params of the depth ``depth + 1`` policy: these params' actor as the frozen meta policy, a fresh
        cooperative actor, the critic copied (module docstring)."""
        dummy = jnp.zeros((1, observation_size), jnp.float32)
        return {"actor": {"meta": params["actor"], "coop": self._coop.init(key, dummy)}, "critic": params["critic"]}

    def _raw(self, tree, obs, depth: int):
        if depth == 0:
            return jnp.split(self._actor.apply(tree, obs), 2, axis=-1)
        loc_m, raw_m = self._raw(tree["meta"], obs, depth - 1)
        loc_c, raw_c, gate = jnp.split(self._coop.apply(tree["coop"], obs), 3, axis=-1)
        w = jax.nn.sigmoid(gate + math.log(self.gate_init / (1.0 - self.gate_init)))
        return (1.0 - w) * loc_m + w * loc_c, (1.0 - w) * raw_m + w * raw_c

    def blend_weights(self, params: dict, obs: jax.Array) -> jax.Array:
        """The outermost cooperative policy's blend weights ``w (..., action_size)`` (``depth >= 1``)."""
        if self.depth == 0:
            raise ValueError("CompositePolicy.blend_weights: a depth-0 policy has no cooperative policy")
        gate = jnp.split(self._coop.apply(params["actor"]["coop"], obs), 3, axis=-1)[2]
        return jax.nn.sigmoid(gate + math.log(self.gate_init / (1.0 - self.gate_init)))

    def make_dist(self, loc, raw):
        scale = rl.gaussian_scale(raw, min_scale=self.min_scale)
        if self.distribution == "tanh_gaussian":
            return rl.TanhGaussian(loc=loc, scale=scale)
        return rl.ClippedGaussian(loc=loc, scale=scale)

    def value(self, params: dict, obs: jax.Array) -> jax.Array:
        """``(..., objectives)`` values, one head per objective."""
        return self._critic.apply(params["critic"], obs)

    def apply(self, params: dict, obs: jax.Array) -> PolicyOutput:
        loc, raw = self._raw(params["actor"], obs, self.depth)
        return PolicyOutput(dist=self.make_dist(loc, raw), value=self.value(params, obs))

    def trainable_mask(self, params: dict) -> dict:
        """False for the frozen meta policy (every leaf under ``actor/meta``), True elsewhere (structure only)."""
        actor = params["actor"]
        if self.depth == 0:
            mask_actor = jax.tree.map(lambda _: True, actor)
        else:
            mask_actor = {"meta": jax.tree.map(lambda _: False, actor["meta"]),
                          "coop": jax.tree.map(lambda _: True, actor["coop"])}
        return {"actor": mask_actor, "critic": jax.tree.map(lambda _: True, params["critic"])}
