"""The one evaluation rollout every trainer uses: a policy run on batched worlds inside one ``lax.scan``.

:func:`policy_rollout` steps ``num_envs`` worlds for ``steps`` env steps through :func:`~jaxprior.core.env.vec_step`
(time limit and auto-reset included) with actions from ``act(obs, key)``, and returns for each world the return
and length of its *first* episode (later episodes of a world are not counted, so every world contributes one
complete episode when ``steps == episode_length``), chosen ``info`` entries at that first episode end, and
optionally a per-step pytree of the caller's choice (``emit``) stacked over the steps.

It is a pure function: callers ``jit`` it (closing over their network and env) and cache the compiled
function themselves. The PPO evaluation (:meth:`jaxprior.core.ppo.PPO.evaluate`), the reward chapter's Table 2.6
evaluation and the STRIDE curriculum's forgetting table and skill traces all call it.
"""

from __future__ import annotations

from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp

from jaxprior.core.env import Env, StepOut, vec_reset, vec_step

#: ``act(obs, key) -> action``: ``obs`` is the batch ``(num_envs, obs)``; ``key`` is this step's key from
#: ``action_keys``, or ``None`` when no keys were given (a deterministic policy).
Act = Callable[[jax.Array, Optional[jax.Array]], jax.Array]


def policy_rollout(
    act: Act,
    env: Env,
    reset_key: jax.Array,
    *,
    num_envs: int,
    steps: int,
    episode_length: int,
    action_keys: Optional[jax.Array] = None,
    final_info: Sequence[str] = (),
    emit: Optional[Callable[[jax.Array, StepOut], Any]] = None,
) -> dict:
    """Run ``act`` on ``num_envs`` freshly reset worlds for ``steps`` steps.

    Args:
      act: the policy (see :data:`Act`).
      env: the single-world env; ``reset_key`` resets all worlds (:func:`~jaxprior.core.env.vec_reset`).
      episode_length: the time limit applied by :func:`~jaxprior.core.env.vec_step`.
      action_keys: ``(steps, 2)`` keys handed to ``act`` one per step (``None``: ``act`` receives ``None``).
      final_info: keys of the env's ``info`` to record at each world's first episode end (float32; 0 for a world
        whose first episode did not end within ``steps``).
      emit: ``emit(obs, step_out)`` called at every step with the observations the policy saw and the step's
        :class:`~jaxprior.core.env.StepOut`; its outputs are stacked along a leading ``steps`` axis.

    Returns ``{"return": (n,), "length": (n,), "final": {key: (n,)}, "emitted": stacked emit outputs or None}``.
    """
    if steps < 1:
        raise ValueError(f"policy_rollout: steps must be >= 1, got {steps}")
    if action_keys is not None and action_keys.shape[0] != steps:
        raise ValueError(f"policy_rollout: action_keys must have {steps} rows (one per step), got {action_keys.shape}")
    keys = tuple(final_info)

    def body(carry, key):
        worlds, alive, ret, length, final = carry
        obs = worlds.obs
        worlds, so = vec_step(env, worlds, act(obs, key), episode_length=episode_length)
        ending = alive * so.done
        final = {k: jnp.where(ending > 0, so.info[k].astype(jnp.float32), final[k]) for k in keys}
        ret = ret + alive * so.reward
        length = length + alive
        alive = alive * (1.0 - so.done)
        return (worlds, alive, ret, length, final), (None if emit is None else emit(obs, so))

    zeros = jnp.zeros((num_envs,))
    init = (vec_reset(env, reset_key, num_envs), jnp.ones((num_envs,)), zeros, zeros,
            {k: jnp.zeros((num_envs,), jnp.float32) for k in keys})
    (_, _, ret, length, final), emitted = jax.lax.scan(body, init, action_keys, length=steps)
    return {"return": ret, "length": length, "final": final, "emitted": emitted}
