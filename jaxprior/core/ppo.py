"""Proximal Policy Optimisation whose whole run is compiled: rollout, reward hooks and update in one scan.

Algorithm: PPO with the clipped surrogate (Schulman et al. 2017, Eq. 7), GAE advantages (Schulman et al.
2016) that bootstrap through time-limit truncation but not through termination (Pardo et al. 2018),
optional value clipping, entropy bonus, running observation normalisation, global-norm gradient clipping.

Shape of the code (PureJaxRL, Lu et al. 2022): :func:`make_train` closes over the config, env, hooks and
network and returns a :class:`PPO` whose

* ``init(key) -> TrainState`` builds the whole state (params, optimiser, normaliser, worlds, hooks, key),
* ``update(state) -> (state, metrics)`` is one pure PPO iteration: a ``lax.scan`` over ``rollout_length``
  env steps (policy, ``vmap``-ed env step, auto-reset, hook rewards all compiled), then GAE, then
  ``update_epochs`` × ``num_minibatches`` SGD steps in nested scans, then every hook's own update,
* ``chunk(state, n) -> (state, metrics)`` scans ``update`` ``n`` times under ``jit`` (metrics stacked
  along a leading axis of length ``n``); the host logs and checkpoints only between chunks,
* ``train(key) -> (state, metrics)`` is the pure full run (init + every update in one scan), jit/vmap-able
  over seeds.

:func:`jaxprior.core.driver.run_ppo` drives chunks with logging, checkpoints, resume and NaN guards.

Hooks (:class:`Hook`) add reward terms computed inside the compiled rollout and extra learners with their
own parameters (the chapter-2 reward prior, the chapter-4 AMP discriminator).

Multi-objective update (off unless a hook asks for it): a hook with ``objectives = K > 0`` returns ``K``
rewards per world instead of one term; they replace the learner's scalar reward (the env reward is then
only logged, the hook decides whether it is one of the objectives; ``reward_scale`` does not apply to them). The network's value then has a
trailing axis of ``K`` (one value head per objective), GAE runs per objective, and the hook's
``combine_advantages`` turns the ``(T, num_envs, K)`` advantages into the one advantage the clipped
surrogate uses (chapter 4's Composite Motion baseline, :mod:`jaxprior.stride.composite`). Programs without
such a hook are unchanged.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal, Mapping, Optional, Sequence

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxprior.core.config import field
from jaxprior.core import rl
from jaxprior.core.networks import ActorCritic
from jaxprior.core.env import Env, VecState, vec_reset, vec_step
from jaxprior.core.rollout import policy_rollout


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Hyper-parameters of :func:`make_train` (defaults: a small continuous-control run on CPU)."""

    num_envs: int = field(64, doc="Parallel worlds stepped together (vmap); must divide by the device count.", low=1)
    rollout_length: int = field(32, doc="Env steps per world per PPO iteration (the unroll length).", low=1)
    total_env_steps: int = field(
        200_000, doc="Env steps of the whole run; iterations = total_env_steps // (num_envs * rollout_length).", low=1
    )
    episode_length: int = field(1000, doc="Time limit in env steps; hitting it truncates (bootstrapped) the episode.", low=1)
    stagger_starts: bool = field(
        False, doc="Start each world's first episode at a random step count in [0, episode_length), so that time-limit "
        "resets spread over the run instead of all worlds resetting together (a saw-tooth in the training curves); "
        "only the first episode of each world is shortened (as legged_gym's random initial episode counters); its "
        "logged length counts the random offset too.")
    num_minibatches: int = field(8, doc="Minibatches per epoch; num_envs * rollout_length must divide by it.", low=1)
    update_epochs: int = field(4, doc="Passes over each rollout batch.", low=1)
    learning_rate: float = field(3e-4, doc="Adam step size.", low=0.0)
    value_learning_rate: Optional[float] = field(
        None, doc="Adam step size of the critic (params['critic']) when set; None = learning_rate for every parameter.",
        low=0.0)
    anneal_lr: bool = field(False, doc="Linearly decay the step size to 0 over the run.")
    max_grad_norm: float = field(0.5, doc="Global-norm gradient clipping threshold.", low=0.0)
    gamma: float = field(0.99, doc="Discount factor.", low=0.0, high=1.0)
    gae_lambda: float = field(0.95, doc="GAE lambda (1 = Monte Carlo, 0 = one-step TD).", low=0.0, high=1.0)
    clip_eps: float = field(0.2, doc="PPO ratio clipping epsilon (Schulman et al. 2017, Eq. 7).", low=0.0, high=1.0)
    value_clip_eps: Optional[float] = field(None, doc="Clip value updates to this range around the old value; none = off.")
    entropy_coef: float = field(0.0, doc="Weight of the entropy bonus.", low=0.0)
    value_coef: float = field(0.5, doc="Weight of the value loss.", low=0.0)
    normalize_obs: bool = field(True, doc="Normalise observations with running mean/variance (Welford/Chan).")
    normalize_advantages: bool = field(True, doc="Standardise advantages per minibatch.")
    reward_scale: float = field(1.0, doc="Multiply env rewards by this before learning (hook rewards are not scaled "
                                "unless scale_hook_rewards).")
    scale_hook_rewards: bool = field(False, doc="reward_scale multiplies the hooks' reward terms too: the whole "
                                     "learned reward is then scaled by one constant, which changes the critic's "
                                     "scale but not the weights of the terms against each other (e.g. Eq. 2.6's "
                                     "R_G + R_D + R_S).")
    policy_hidden: tuple[int, ...] = field((64, 64), doc="Hidden layer widths of the actor MLP.")
    value_hidden: tuple[int, ...] = field((64, 64), doc="Hidden layer widths of the critic MLP.")
    activation: Literal["tanh", "relu", "swish", "elu"] = field("tanh", doc="Hidden activation of both MLPs.")
    distribution: Literal["tanh_gaussian", "clipped_gaussian"] = field(
        "tanh_gaussian", doc="Continuous action distribution (discrete envs always use a categorical)."
    )
    updates_per_chunk: int = field(10, doc="PPO iterations compiled into one chunk; logging/checkpoints happen between chunks.", low=1)
    eval_envs: int = field(16, doc="Worlds used by the deterministic evaluation at the end of a run.", low=1)

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.rollout_length

    @property
    def num_updates(self) -> int:
        return max(1, self.total_env_steps // self.batch_size)

    def check(self) -> None:
        if self.batch_size % self.num_minibatches:
            raise ValueError(
                f"PPOConfig: num_envs * rollout_length = {self.batch_size} must be divisible by "
                f"num_minibatches = {self.num_minibatches}"
            )


@struct.dataclass
class StepData:
    """One batched transition as seen by a :class:`Hook` inside the rollout (leading axis = worlds)."""

    obs: jax.Array  # raw (unnormalised) observation s_t
    action: jax.Array  # env action a_t (after the distribution's postprocess)
    next_obs: jax.Array  # true next observation s'_t (before any auto-reset)
    reward: jax.Array  # env reward r_t
    terminated: jax.Array
    done: jax.Array
    info: dict  # env per-step info of the stepped worlds


class Hook:
    """Extension point: extra reward terms and extra learners inside the compiled PPO loop.

    Subclass and override what you need. ``state`` is global (params, optimiser state of the hook's own
    model); ``carry`` is per world (leading axis ``num_envs``, e.g. a window of recent features) and is
    threaded through the rollout scan. Everything must be JAX-traceable; no host callbacks are needed.
    """

    name: str = "hook"
    #: ``K > 0``: a multi-objective hook (module docstring): :meth:`reward` returns ``(num_envs, K)`` rewards
    #: that replace the learner's reward, and :meth:`combine_advantages` is called; at most one per PPO.
    objectives: int = 0

    def init(self, key: jax.Array, env: Env) -> Any:
        """Global hook state (parameters, optimiser state); ``()`` if none."""
        return ()

    def init_carry(self, key: jax.Array, num_envs: int) -> Any:
        """Per-world carry threaded through the rollout; ``()`` if none."""
        return ()

    def reward(self, state: Any, carry: Any, step: StepData) -> tuple[Any, jax.Array, dict]:
        """Return ``(carry, reward (num_envs,), metrics)``; the reward is added to the env reward."""
        return carry, jnp.zeros_like(step.reward), {}

    def update(self, state: Any, batch: StepData, key: jax.Array) -> tuple[Any, dict]:
        """Update the hook's own model on the rollout (leaves shaped ``(T, num_envs, ...)``)."""
        return state, {}

    def combine_advantages(self, state: Any, advantages: jax.Array) -> tuple[jax.Array, dict]:
        """Multi-objective hooks only: ``(T, num_envs, K)`` per-objective GAE advantages -> ``((T, num_envs),
        metrics)``, the advantage of the policy loss."""
        raise NotImplementedError(f"{type(self).__name__}: a hook with objectives > 0 must define combine_advantages")


@struct.dataclass
class Transition:
    obs: jax.Array
    raw_action: jax.Array
    log_prob: jax.Array
    reward: jax.Array
    terminated: jax.Array
    done: jax.Array
    next_obs: jax.Array
    objectives: Optional[jax.Array] = None  # (num_envs, K) rewards of a multi-objective hook; None without one


@struct.dataclass
class TrainState:
    """The whole PPO state; ``worlds`` and ``hook_carries`` carry a leading ``num_envs`` axis."""

    params: Any
    opt_state: Any
    obs_stats: rl.RunningStats
    worlds: VecState
    hook_states: tuple
    hook_carries: tuple
    key: jax.Array
    update_step: jax.Array  # int32 scalar: completed PPO iterations


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    """Global-norm clipping, then Adam (eps 1e-5) at ``learning_rate``, linearly decayed to 0 with ``anneal_lr``.

    With ``value_learning_rate`` set, the critic's parameters (the ``"critic"`` subtree of the params, as
    :class:`~jaxprior.core.networks.ActorCritic` names it) get their own Adam at that step size, the rest
    at ``learning_rate`` (the thesis' ch. 2 actor 3e-4 / critic 1e-3); the clip still sees one global norm.
    A params tree without a ``"critic"`` entry is refused at ``init``.
    """
    total = config.num_updates * config.update_epochs * config.num_minibatches

    def rate(value):
        return optax.linear_schedule(value, 0.0, total) if config.anneal_lr else value

    # (optax.flatten, one vector for clip + Adam, cut the op count but made the CPU SGD step ~1.4x slower:
    # measured with benchmarks/profile_steps.py; not used.)
    adam = optax.adam(rate(config.learning_rate), eps=1e-5)
    if config.value_learning_rate is not None:
        def labels(params):
            if not isinstance(params, Mapping) or "critic" not in params:
                raise ValueError("PPOConfig.value_learning_rate needs a policy network whose params hold a 'critic' "
                                 f"entry (as ActorCritic's); got top-level keys {list(params) if isinstance(params, Mapping) else type(params).__name__}")
            return {k: jax.tree.map(lambda _, lab="critic" if k == "critic" else "rest": lab, v) for k, v in params.items()}

        adam = optax.multi_transform(
            {"rest": adam, "critic": optax.adam(rate(config.value_learning_rate), eps=1e-5)}, labels)
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), adam)


class PPO:
    """Compiled PPO for one (config, env, hooks, network); see the module docstring."""

    def __init__(self, config: PPOConfig, env: Env, hooks: Sequence[Hook] = (), network=None, mesh=None):
        config.check()
        self.config = config
        self.env = env
        self.hooks = tuple(hooks)
        names = [h.name for h in self.hooks]
        if len(set(names)) != len(names):
            raise ValueError(f"make_train: hook names must be unique, got {names}")
        multi = [i for i, h in enumerate(self.hooks) if getattr(h, "objectives", 0)]
        if len(multi) > 1:
            raise ValueError(f"make_train: at most one multi-objective hook (objectives > 0), got {[names[i] for i in multi]}")
        self._objective_hook = multi[0] if multi else None
        self.network = network or ActorCritic(
            env.action_size,
            discrete=env.discrete,
            policy_hidden=config.policy_hidden,
            value_hidden=config.value_hidden,
            activation=config.activation,
            distribution=config.distribution,
        )
        self.optimizer = make_optimizer(config)
        trainable = getattr(self.network, "trainable_mask", None)
        if trainable is not None:
            # Adam moments only for the trainable leaves: frozen ones get a zero gradient and keep their value
            # (see update), so moments for them would be zeros updated every step (STRIDE: 7 of 8 slots).
            # The clip's global norm is unchanged, the frozen gradients being zero.
            self.optimizer = optax.masked(self.optimizer, trainable)
        if mesh is not None:  # the worlds are split over the mesh: refused here, before anything compiles
            from jaxprior.core import parallel

            parallel.check_batch(mesh, "ppo.num_envs", config.num_envs)
        self.mesh = mesh
        self._chunk_cache: dict[int, Any] = {}

    # ------------------------------------------------------------------ state
    def init(self, key: jax.Array) -> TrainState:
        c = self.config
        k_net, k_env, k_hooks, k_carry, k_run = jax.random.split(key, 5)
        params = self.network.init(k_net, self.env.observation_size)
        worlds = vec_reset(self.env, k_env, c.num_envs)
        if c.stagger_starts:  # a key of its own, so the other streams do not change with the switch
            start = jax.random.randint(jax.random.fold_in(k_env, 1), (c.num_envs,), 0, c.episode_length, jnp.int32)
            worlds = worlds.replace(steps=start)
        hk = jax.random.split(k_hooks, max(1, len(self.hooks)))
        hc = jax.random.split(k_carry, max(1, len(self.hooks)))
        return TrainState(
            params=params,
            opt_state=self.optimizer.init(params),
            obs_stats=rl.running_stats_init((self.env.observation_size,)),
            worlds=worlds,
            hook_states=tuple(h.init(hk[i], self.env) for i, h in enumerate(self.hooks)),
            hook_carries=tuple(h.init_carry(hc[i], c.num_envs) for i, h in enumerate(self.hooks)),
            key=k_run,
            update_step=jnp.zeros((), jnp.int32),
        )

    # ------------------------------------------------------------------ policy
    def normalize(self, stats, obs):
        """The observations as the network sees them (running normalisation when ``config.normalize_obs``)."""
        return rl.normalize(stats, obs) if self.config.normalize_obs else obs

    def act(self, params, stats, obs, key=None):
        """The policy's env action for raw ``obs``: a sample with ``key``, the distribution's mode without."""
        dist = self.network.apply(params, self.normalize(stats, obs)).dist
        return dist.postprocess(dist.mode() if key is None else dist.sample(key))

    # ------------------------------------------------------------------ rollout
    def _rollout(self, state: TrainState):
        c = self.config

        def env_step(carry, key):
            worlds, hook_carries = carry
            obs = worlds.obs
            with jax.named_scope("policy"):
                out = self.network.apply(state.params, self.normalize(state.obs_stats, obs))
                raw = out.dist.sample(key)
                log_prob = out.dist.log_prob(raw)
                action = out.dist.postprocess(raw)
            with jax.named_scope("env_step"):
                worlds, so = vec_step(self.env, worlds, action, episode_length=c.episode_length)
            step = StepData(obs, action, so.final_obs, so.reward, so.terminated, so.done, so.info)
            reward = so.reward * c.reward_scale
            new_carries, hook_metrics, objectives = [], {}, None
            for i, (h, hs, hc) in enumerate(zip(self.hooks, state.hook_states, hook_carries)):
                with jax.named_scope("hook_reward"):
                    hc, r, m = h.reward(hs, hc, step)
                if i == self._objective_hook:  # (num_envs, K) objective rewards, kept apart from the scalar
                    objectives = r
                else:
                    reward = reward + (r * c.reward_scale if c.scale_hook_rewards else r)
                new_carries.append(hc)
                hook_metrics[f"{h.name}/reward"] = jnp.mean(r)
                hook_metrics.update({f"{h.name}/{k}": jnp.mean(v) for k, v in m.items()})
            tr = Transition(obs, raw, log_prob, reward, so.terminated, so.done, so.final_obs, objectives)
            return (worlds, tuple(new_carries)), (tr, step, hook_metrics)

        key, k_roll = jax.random.split(state.key)
        with jax.named_scope("ppo_rollout"):  # named scopes only label ops (benchmarks/profile_trace.py)
            (worlds, carries), (traj, steps, hook_metrics) = jax.lax.scan(
                env_step, (state.worlds, state.hook_carries), jax.random.split(k_roll, c.rollout_length)
            )
        return key, worlds, carries, traj, steps, hook_metrics

    # ------------------------------------------------------------------ loss
    def _loss(self, params, stats, mb: dict):
        c = self.config
        out = self.network.apply(params, self.normalize(stats, mb["obs"]))
        log_prob = out.dist.log_prob(mb["raw_action"])
        adv = mb["advantages"]
        if c.normalize_advantages:
            adv = rl.normalize_advantages(adv)
        pg_loss, pg_info = rl.ppo_policy_loss(log_prob, mb["log_prob"], adv, clip_eps=c.clip_eps)
        v_loss = rl.ppo_value_loss(out.value, mb["values"], mb["returns"], clip_eps=c.value_clip_eps)
        entropy = jnp.mean(out.dist.entropy(mb["entropy_key"]))
        total = pg_loss + c.value_coef * v_loss - c.entropy_coef * entropy + out.aux_loss
        metrics = {
            "policy_loss": pg_loss,
            "value_loss": v_loss,
            "entropy": entropy,
            "approx_kl": pg_info["approx_kl"],
            "clip_fraction": pg_info["clip_fraction"],
            **{f"aux/{k}": v for k, v in out.aux.items()},
        }
        return total, metrics

    # ------------------------------------------------------------------ one iteration
    def update(self, state: TrainState) -> tuple[TrainState, dict]:
        """One PPO iteration (pure): rollout, GAE, SGD epochs, hook updates."""
        c = self.config
        key, worlds, carries, traj, steps, hook_metrics = self._rollout(state)
        stats = state.obs_stats
        with jax.named_scope("ppo_gae"):
            if c.normalize_obs:
                stats = rl.running_stats_update(stats, traj.obs)
            values = self.network.value(state.params, self.normalize(stats, traj.obs))
            next_values = self.network.value(state.params, self.normalize(stats, traj.next_obs))
            if self._objective_hook is None:
                advantages, returns = rl.gae(
                    traj.reward, values, next_values, traj.terminated, traj.done, gamma=c.gamma, lam=c.gae_lambda
                )
            else:
                advantages, returns, mo_metrics = self._objective_advantages(state, traj, values, next_values)
        batch = {
            "obs": traj.obs,
            "raw_action": traj.raw_action,
            "log_prob": traj.log_prob,
            "values": values,
            "advantages": advantages,
            "returns": returns,
        }
        batch = jax.tree.map(lambda x: x.reshape((c.batch_size,) + x.shape[2:]), batch)
        mb_size = c.batch_size // c.num_minibatches

        trainable = getattr(self.network, "trainable_mask", None)
        mask = trainable(state.params) if trainable is not None else None

        def sgd_step(carry, mb):
            params, opt_state = carry
            (_, m), grads = jax.value_and_grad(self._loss, has_aux=True)(params, stats, mb)
            if mask is not None:  # frozen leaves: no gradient, and kept bit-identical after the step
                grads = jax.tree.map(lambda g, t: jnp.where(t, g, jnp.zeros_like(g)), grads, mask)
            updates, opt_state = self.optimizer.update(grads, opt_state, params)
            new_params = optax.apply_updates(params, updates)
            if mask is not None:
                new_params = jax.tree.map(lambda n, o, t: jnp.where(t, n, o), new_params, params, mask)
            m["grad_norm"] = optax.tree.norm(grads)
            names[:] = sorted(m)  # the scalar metrics travel as one vector: one write per step, not one each
            for k in names:
                if jnp.ndim(m[k]) != 0:
                    raise ValueError(f"PPO: loss metric {k!r} must be a scalar (network aux metrics are batch "
                                     f"means), got shape {jnp.shape(m[k])}")
            return (new_params, opt_state), jnp.stack([jnp.asarray(m[k], jnp.float32) for k in names])

        names: list[str] = []

        def epoch(carry, k):
            k_perm, k_ent = jax.random.split(k)
            perm = jax.random.permutation(k_perm, c.batch_size)
            shuffled = jax.tree.map(lambda x: x[perm].reshape((c.num_minibatches, mb_size) + x.shape[1:]), batch)
            shuffled["entropy_key"] = jax.random.split(k_ent, c.num_minibatches)
            return jax.lax.scan(sgd_step, carry, shuffled)

        key, k_epochs, k_hooks, k_post = jax.random.split(key, 4)
        with jax.named_scope("ppo_sgd"):
            (params, opt_state), stacked = jax.lax.scan(
                epoch, (state.params, state.opt_state), jax.random.split(k_epochs, c.update_epochs)
            )
            losses = {k: stacked[..., i] for i, k in enumerate(names)}
        post_update = getattr(self.network, "post_update", None)
        if post_update is not None:  # non-gradient parameter updates, e.g. a VQ codebook's EMA (thesis §4.3.2)
            with jax.named_scope("ppo_post_update"):
                params, post_metrics = post_update(params, self.normalize(stats, traj.obs), k_post)
            hook_metrics.update({f"net/{k}": v for k, v in post_metrics.items()})
        hook_states = []
        hook_keys = jax.random.split(k_hooks, max(1, len(self.hooks)))
        for i, (h, hs) in enumerate(zip(self.hooks, state.hook_states)):
            with jax.named_scope("hook_update"):
                hs, m = h.update(hs, steps, hook_keys[i])
            hook_states.append(hs)
            hook_metrics.update({f"{h.name}/{k}": v for k, v in m.items()})

        if self._objective_hook is not None:
            hook_metrics.update(mo_metrics)
        episodes = jnp.sum(traj.done)
        metrics = {
            **jax.tree.map(jnp.mean, losses),
            **jax.tree.map(jnp.mean, hook_metrics),
            "reward": jnp.mean(traj.reward),
            "episode_return": jnp.mean(worlds.last_return),
            "episode_length": jnp.mean(worlds.last_length.astype(jnp.float32)),
            "episodes_done": episodes,
            "explained_variance": rl.explained_variance(values, returns),
            # NaN/Inf anywhere in the parameters makes this non-finite, which the driver's guard catches.
            "param_max_abs": jnp.max(jnp.stack([jnp.max(jnp.abs(p)) for p in jax.tree.leaves(params)])),
        }
        new_state = TrainState(
            params=params,
            opt_state=opt_state,
            obs_stats=stats,
            worlds=worlds,
            hook_states=tuple(hook_states),
            hook_carries=carries,
            key=key,
            update_step=state.update_step + 1,
        )
        return new_state, metrics

    def _objective_advantages(self, state: TrainState, traj: Transition, values, next_values):
        """GAE per objective of the multi-objective hook, combined by its ``combine_advantages``; returns
        ``(advantages (T, N), returns (T, N, K), metrics)``."""
        c = self.config
        h = self.hooks[self._objective_hook]
        r = traj.objectives
        if r is None or r.ndim != 3 or values.shape != r.shape:
            raise ValueError(
                f"PPO: the multi-objective hook {h.name!r} returned rewards of shape "
                f"{None if r is None else tuple(r.shape[1:])} per step; expected (num_envs, K) with K = "
                f"{h.objectives} and a network whose value has that trailing axis, got values {tuple(values.shape)}")
        term = jnp.broadcast_to(traj.terminated[..., None], r.shape)
        done = jnp.broadcast_to(traj.done[..., None], r.shape)
        adv_k, returns = rl.gae(r, values, next_values, term, done, gamma=c.gamma, lam=c.gae_lambda)
        advantages, m = h.combine_advantages(state.hook_states[self._objective_hook], adv_k)
        return advantages, returns, {f"{h.name}/{k}": v for k, v in m.items()}

    # ------------------------------------------------------------------ compiled drivers
    def scan_updates(self, state: TrainState, n: int):
        """``n`` PPO iterations as one ``lax.scan`` (not jitted: :meth:`chunk` jits it; benchmarks lower it)."""
        def body(s, _):
            s, m = self.update(s)
            if self.mesh is not None:
                from jaxprior.core import parallel

                s = parallel.constrain_train_state(s, self.mesh)
            return s, m

        return jax.lax.scan(body, state, None, length=n)

    def chunk(self, state: TrainState, n: int) -> tuple[TrainState, dict]:
        """Run ``n`` PPO iterations as one compiled call (compiled once per distinct ``n``)."""
        fn = self._chunk_cache.get(n)
        if fn is None:
            if self.mesh is None:
                fn = jax.jit(lambda s: self.scan_updates(s, n))
            else:
                from jaxprior.core import parallel

                shardings = parallel.train_state_shardings(state, self.mesh)
                fn = jax.jit(
                    lambda s: self.scan_updates(s, n),
                    in_shardings=(shardings,),
                    out_shardings=(shardings, parallel.replicated(self.mesh)),
                )
            self._chunk_cache[n] = fn
        return fn(state)

    def compiled_chunks(self) -> dict[int, Any]:
        """The jitted functions :meth:`chunk` has built so far, by chunk length (to check compilation counts)."""
        return {n: fn for n, fn in self._chunk_cache.items() if isinstance(n, int)}

    def train(self, key: jax.Array) -> tuple[TrainState, dict]:
        """The whole run as one pure function of the key (jit/vmap over seeds as you like)."""
        return self.scan_updates(self.init(key), self.config.num_updates)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, state: TrainState, key: jax.Array, *, num_envs: Optional[int] = None, deterministic=True):
        """Mean undiscounted return of ``num_envs`` full episodes (no truncation before ``episode_length``).

        Uses the policy's mode when ``deterministic``; each world stops accumulating at its first episode end.
        """
        c = self.config
        n = num_envs or c.eval_envs
        return _evaluate(self, state.params, state.obs_stats, key, n, deterministic)


def _evaluate(ppo: PPO, params, stats, key, n: int, deterministic: bool):
    fn = ppo._chunk_cache.get(("eval", n, deterministic))
    if fn is None:
        length = ppo.config.episode_length

        def run(params, stats, key):
            k_env, k_act = jax.random.split(key)
            act = lambda obs, k: ppo.act(params, stats, obs, None if deterministic else k)  # noqa: E731
            out = policy_rollout(act, ppo.env, k_env, num_envs=n, steps=length, episode_length=length,
                                 action_keys=jax.random.split(k_act, length))
            ret = out["return"]
            return {"eval_return": jnp.mean(ret), "eval_return_std": jnp.std(ret), "eval_length": jnp.mean(out["length"])}

        fn = jax.jit(run)
        ppo._chunk_cache[("eval", n, deterministic)] = fn
    return fn(params, stats, key)


def make_train(config: PPOConfig, env: Env, hooks: Sequence[Hook] = (), network=None, mesh=None) -> PPO:
    """Build the compiled PPO for ``env``; ``train = make_train(...).train`` is a pure ``train(key)``."""
    return PPO(config, env, hooks, network, mesh)
