"""DART's imagination (thesis ch. 3, Sec. 3.3.3): rollouts of the policy inside the world model of
:mod:`jaxprior.dart.world_model` (its module docstring tells the sequence layout, the KV-cache refill on
overflow and the two decode options, ``'sequential'`` and ``'parallel'``). :func:`imagine` is one jit-compiled
``lax.scan`` over the H imagined steps; :class:`Rollout` is what it returns.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, Literal, Optional

import jax
import jax.numpy as jnp
from flax import struct

from jaxprior.core.transformer import init_kv_cache
from jaxprior.dart.world_model import WorldModelConfig, WorldModelNet, check_config, check_int, check_shape

__all__ = ["Rollout", "imagine"]




@struct.dataclass
class Rollout:
    """An imagined rollout of H steps from the last context frame.

    tokens: (B, H+1, K) int32; ``tokens[:, 0]`` is the last real context frame, ``tokens[:, h+1]`` the frame
      imagined after ``actions[:, h]``.
    actions: (B, H) int32 chosen by the policy from ``tokens[:, h]``.
    rewards: (B, H) float32, sampled sign in {-1, 0, 1} (``reward_mode='sample'``) or the expectation
      ``p(+1) - p(-1)`` (``'mean'``).
    dones: (B, H) bool sampled from the termination head; done_probs: (B, H) float32 its probability.
    extras: the policy's per-step extras, every leaf stacked to (B, H, ...) (leaves without a batch axis to
      (H, ...)).
    policy_carry: the policy carry after the last step (to evaluate the policy/critic on ``tokens[:, H]``).
    reward_logits: (B, H, 3) and done_logits: (B, H, 2) float32.
    token_logits: (B, H, K, N) float32 logits of every imagined token (before temperature), or None unless
      ``return_logits=True``.
    """

    tokens: jax.Array
    actions: jax.Array
    rewards: jax.Array
    dones: jax.Array
    done_probs: jax.Array
    extras: Any
    policy_carry: Any
    reward_logits: jax.Array
    done_logits: jax.Array
    token_logits: Optional[jax.Array] = None


def _sample_tokens(key, logits, temperature):
    """Categorical sample at ``temperature``; temperature <= 0 gives the argmax."""
    t = jnp.asarray(temperature, jnp.float32)
    sampled = jax.random.categorical(key, logits / jnp.maximum(t, 1e-6), axis=-1)
    return jnp.where(t > 0, sampled, jnp.argmax(logits, axis=-1)).astype(jnp.int32)


def _move_batch_axis(x):
    return jnp.swapaxes(x, 0, 1) if jnp.ndim(x) >= 2 else x


@functools.partial(jax.jit, static_argnames=("policy_fn", "horizon", "cfg", "reward_mode", "return_logits"))
def _imagine(params, policy_carry, context_tokens, context_actions, key, temperature, *, policy_fn, horizon, cfg,
             reward_mode, return_logits):
    if cfg.decode == "parallel":
        return _imagine_parallel(params, policy_carry, context_tokens, context_actions, key, temperature,
                                 policy_fn=policy_fn, horizon=horizon, cfg=cfg, reward_mode=reward_mode,
                                 return_logits=return_logits)
    model = WorldModelNet(cfg)
    b, _, k = context_tokens.shape
    tcfg = cfg.transformer
    cache = init_kv_cache(tcfg, b)
    with jax.named_scope("wm_prefill"):  # scopes only label ops (benchmarks/profile_trace.py)
        cache = model.apply(params, context_tokens, context_actions, cache, method=WorldModelNet.prefill)

    def refresh(cache, frame):
        # IRIS WorldModelEnv: restart the cache from the current frame alone when the next step would overflow.
        fresh = init_kv_cache(tcfg, b, dtype=cache.keys.dtype)
        if k == 1:
            return fresh
        x = model.apply(params, frame[:, : k - 1], method=WorldModelNet.embed_tokens)
        _, fresh = model.apply(params, x, fresh, method=WorldModelNet.decode)
        return fresh

    def keep(cache, frame):
        return cache

    signs = jnp.asarray([-1.0, 0.0, 1.0], jnp.float32)

    def step(carry, step_key):
        cache, frame, pcarry = carry
        k_policy, k_reward, k_done, k_tokens = jax.random.split(step_key, 4)
        with jax.named_scope("wm_refresh"):
            cache = jax.lax.cond(cache.length + k + 1 > tcfg.max_len, refresh, keep, cache, frame)
        action, pcarry, extras = _act(policy_fn, pcarry, frame, k_policy, b)
        with jax.named_scope("wm_action"):
            logits0, reward_logits, done_logits, cache = model.apply(params, frame[:, k - 1], action, cache,
                                                                     method=WorldModelNet.step_action)
        token0 = _sample_tokens(jax.random.fold_in(k_tokens, 0), logits0, temperature)

        def next_token(inner, index):
            cache, token = inner
            logits, cache = model.apply(params, token, cache, method=WorldModelNet.step_token)
            new = _sample_tokens(jax.random.fold_in(k_tokens, index), logits, temperature)
            return (cache, new), (new, logits)

        with jax.named_scope("wm_tokens"):
            (cache, _), (rest, rest_logits) = jax.lax.scan(next_token, (cache, token0), jnp.arange(1, k))
        new_frame = jnp.concatenate([token0[:, None], jnp.swapaxes(rest, 0, 1)], axis=1)
        reward_probs = jax.nn.softmax(reward_logits, axis=-1)
        if reward_mode == "sample":
            reward = signs[jax.random.categorical(k_reward, reward_logits, axis=-1)]
        else:
            reward = reward_probs @ signs
        done_prob = jax.nn.softmax(done_logits, axis=-1)[:, 1]
        done = jax.random.uniform(k_done, (b,)) < done_prob
        out = dict(token=new_frame, action=action, reward=reward, done=done, done_prob=done_prob, extras=extras,
                   reward_logits=reward_logits, done_logits=done_logits)
        if return_logits:
            out["token_logits"] = jnp.concatenate([logits0[:, None], jnp.swapaxes(rest_logits, 0, 1)], axis=1)
        return (cache, new_frame, pcarry), out

    first = context_tokens[:, -1].astype(jnp.int32)
    (_, _, pcarry), outs = jax.lax.scan(step, (cache, first, policy_carry), jax.random.split(key, horizon))
    return _rollout(first, outs, pcarry, return_logits)


def _act(policy_fn, pcarry, frame, key, batch):
    """One imagined step's action from ``policy_fn`` (both decode options): ``(int32 actions (batch,), carry,
    extras)``; a policy that returns another shape is refused while tracing."""
    with jax.named_scope("policy_act"):
        action, pcarry, extras = policy_fn(pcarry, frame, key)
    if tuple(jnp.shape(action)) != (batch,):
        raise ValueError(f"imagination.imagine: policy_fn must return actions of shape ({batch},) (batch), got "
                         f"shape {tuple(jnp.shape(action))}")
    return jnp.asarray(action).astype(jnp.int32), pcarry, extras


def _reward_and_done(reward_logits, done_logits, k_reward, k_done, reward_mode):
    """Reward (sampled sign or its expectation), done sample and done probability of one imagined step."""
    signs = jnp.asarray([-1.0, 0.0, 1.0], jnp.float32)
    if reward_mode == "sample":
        reward = signs[jax.random.categorical(k_reward, reward_logits, axis=-1)]
    else:
        reward = jax.nn.softmax(reward_logits, axis=-1) @ signs
    done_prob = jax.nn.softmax(done_logits, axis=-1)[:, 1]
    done = jax.random.uniform(k_done, (reward_logits.shape[0],)) < done_prob
    return reward, done, done_prob


def _imagine_parallel(params, policy_carry, context_tokens, context_actions, key, temperature, *, policy_fn,
                      horizon, cfg, reward_mode, return_logits):
    """The rollout of :func:`imagine` with ``decode='parallel'`` (module doc, "Decode options"), traced inside
    :func:`_imagine`: per step one cached pass writing ``[z_t, a_t]`` (reward and done at ``a_t``) and one
    read-only pass of the prediction tokens giving all K logits of ``z_{t+1}``, sampled independently."""
    model = WorldModelNet(cfg)
    b, c, k = context_tokens.shape
    tcfg = cfg.transformer
    cache = init_kv_cache(tcfg, b)
    with jax.named_scope("wm_prefill"):
        cache = model.apply(params, context_tokens[:, :-1], context_actions, cache, method=WorldModelNet.prefill_steps)

    def refresh(cache):
        # As the sequential rollout (IRIS WorldModelEnv): restart from the current frame alone, which this
        # step writes first; the cache is emptied.
        return init_kv_cache(tcfg, b, dtype=cache.keys.dtype)

    def keep(cache):
        return cache

    def step(carry, step_key):
        cache, frame, pcarry = carry
        k_policy, k_reward, k_done, k_tokens = jax.random.split(step_key, 4)
        with jax.named_scope("wm_refresh"):  # the step writes K + 1 positions, then predicts K more
            cache = jax.lax.cond(cache.length + 2 * k + 1 > tcfg.max_len, refresh, keep, cache)
        action, pcarry, extras = _act(policy_fn, pcarry, frame, k_policy, b)
        with jax.named_scope("wm_action"):
            reward_logits, done_logits, cache = model.apply(params, frame, action, cache,
                                                            method=WorldModelNet.step_frame)
        with jax.named_scope("wm_tokens"):
            logits = model.apply(params, cache, method=WorldModelNet.predict_frame)     # (B, K, N)
        new_frame = _sample_tokens(k_tokens, logits, temperature)
        reward, done, done_prob = _reward_and_done(reward_logits, done_logits, k_reward, k_done, reward_mode)
        out = dict(token=new_frame, action=action, reward=reward, done=done, done_prob=done_prob, extras=extras,
                   reward_logits=reward_logits, done_logits=done_logits)
        if return_logits:
            out["token_logits"] = logits
        return (cache, new_frame, pcarry), out

    first = context_tokens[:, -1].astype(jnp.int32)
    (_, _, pcarry), outs = jax.lax.scan(step, (cache, first, policy_carry), jax.random.split(key, horizon))
    return _rollout(first, outs, pcarry, return_logits)


def _rollout(first, outs, pcarry, return_logits) -> Rollout:
    """The :class:`Rollout` of a scan's per-step outputs (time-major) from the first frame ``first``."""
    tokens = jnp.concatenate([first[:, None], jnp.swapaxes(outs["token"], 0, 1)], axis=1)
    return Rollout(tokens=tokens, actions=_move_batch_axis(outs["action"]), rewards=_move_batch_axis(outs["reward"]),
                   dones=_move_batch_axis(outs["done"]), done_probs=_move_batch_axis(outs["done_prob"]),
                   extras=jax.tree.map(_move_batch_axis, outs["extras"]), policy_carry=pcarry,
                   reward_logits=_move_batch_axis(outs["reward_logits"]),
                   done_logits=_move_batch_axis(outs["done_logits"]),
                   token_logits=_move_batch_axis(outs["token_logits"]) if return_logits else None)


def imagine(params, policy_fn: Callable, policy_carry, context_tokens, context_actions, horizon: int,
            key: jax.Array, temperature: float = 1.0, *, cfg: WorldModelConfig,
            reward_mode: Literal["sample", "mean"] = "sample", return_logits: bool = False) -> Rollout:
    """Roll the world model out for ``horizon`` steps with a policy, all in one jitted ``lax.scan``.

    Args:
      params: variables from :func:`init`.
      policy_fn: ``policy_fn(policy_carry, tokens (B,K) int32, key) -> (action (B,) int, policy_carry, extras)``;
        a hashable callable (a module-level function or a fixed ``functools.partial``): it is a static
        argument, so a new function object recompiles. It is called once per step on the current frame.
      policy_carry: any pytree (e.g. the DART MEM token after a burn-in over the context), threaded through.
      context_tokens: (B, C, K) int real frames z_1..z_C, 1 <= C <= context_steps - 1 (C = 1 when K = 1 is also
        allowed). The rollout starts from z_C.
      context_actions: (B, C-1) int, the real actions a_1..a_{C-1} taken between the context frames (the
        action at z_C is the policy's first choice). Not ``(B, C)``: an action taken at z_C would contradict
        the policy's own first action, so it is not asked for.
      horizon: H, the number of imagined steps (static).
      key: randomness of the policy, the tokens, the rewards and the dones.
      temperature: of the observation-token sampling; <= 0 picks the most likely token (greedy).
      cfg: the model's config.
      reward_mode: 'sample' draws sign(r) from the reward head (IRIS); 'mean' returns its expectation.
      return_logits: also return every imagined token's logits (B, H, K, N).

    Cache: prefill uses C(K+1) - 2 positions and each step K + 1, so with ``C + H <= context_steps`` the cache
    never fills up; otherwise, before a step that would not fit, it is restarted from the current frame (IRIS).
    With ``cfg.decode == 'parallel'`` prefill writes the (C-1)(K+1) positions of the whole context steps, a
    step writes K + 1 and looks K further ahead without writing; the same ``C + H <= context_steps`` bound
    holds and the restart comes before the same step (for K >= 2; module doc, "Decode options").
    """
    where = "imagination.imagine"
    check_config(where, cfg)
    k = cfg.tokens_per_frame
    check_shape(where, "context_tokens", context_tokens, (None, None, k),
                 f"(batch, context frames C, K={k} tokens_per_frame)")
    b, c, _ = context_tokens.shape
    if b < 1 or c < 1:
        raise ValueError(f"{where}: context_tokens needs at least one batch row and one frame, got shape "
                         f"{tuple(context_tokens.shape)}")
    max_c = cfg.context_steps - 1 if k > 1 or cfg.decode == "parallel" else cfg.context_steps
    if c > max_c:
        need = "C(K+1) - 2 + K + 1" if cfg.decode == "sequential" else "(C-1)(K+1) + K + 1 + K"
        raise ValueError(f"{where}: at most {max_c} context frames fit with a first imagined step into "
                         f"context_steps={cfg.context_steps} ({need} <= max_len), got C={c}")
    check_shape(where, "context_actions", context_actions, (b, c - 1),
                 "(batch, C - 1): the actions between the context frames")
    check_int(where, "context_tokens", context_tokens, cfg.vocab_size, "observation token ids, vocab_size")
    if c > 1:
        check_int(where, "context_actions", context_actions, cfg.num_actions, "action ids, num_actions")
    context_actions = jnp.asarray(context_actions).astype(jnp.int32)
    if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 1:
        raise ValueError(f"{where}: horizon must be a positive int, got {horizon!r}")
    if reward_mode not in ("sample", "mean"):
        raise ValueError(f"{where}: reward_mode must be 'sample' or 'mean', got {reward_mode!r}")
    if not callable(policy_fn):
        raise TypeError(f"{where}: policy_fn must be callable, got {type(policy_fn).__name__}")
    return _imagine(params, policy_carry, jnp.asarray(context_tokens).astype(jnp.int32), context_actions, key,
                    jnp.asarray(temperature, jnp.float32), policy_fn=policy_fn, horizon=horizon, cfg=cfg,
                    reward_mode=reward_mode, return_logits=bool(return_logits))
