"""The learned reward of thesis Eq. 2.6-2.9 as a PPO :class:`~jaxprior.core.ppo.Hook`.

R = R_G + w_D·R_D + w_S·R_S: the env already returns the task reward R_G (Eq. 2.7, start-goal normalised
by the excavator env); this hook adds R_D = 1 − KL(p_ND ‖ q_D) over the last 32 steps of the three
dynamic features (Eq. 2.8) and R_S = 1 − KL(p_NI ‖ q_I) over the safety inputs (Eq. 2.9), both bounded by
:func:`jaxprior.reward.kl_reward.kl_to_reward` (see that module for every normalisation constant).

Everything runs inside the compiled rollout: the frozen :class:`~jaxprior.reward.kl_reward.ExpertPrior`
is the hook's state (so it travels with checkpoints), the per-world feature windows are its carry, and
no host round-trip happens. The setting's weights ``(w_D, w_S)`` are part of the hook state (arrays, not
Python constants), so the four settings share one compiled PPO iteration: :meth:`RewardPriorHook.state_for`
builds the state of another setting, to be put into a fresh train state, without a recompile. Both terms are always computed and logged (``prior/dynamic_reward``,
``prior/safety_reward``, the KLs) so the four reward settings of Table 2.6 / Fig. 2.12 can be compared
on the same curves; only the enabled ones are added to the reward.

**Absorbing goal for the prior terms** (``goal_value``, a deviation, 0 = off). With the env's
``goal_bonus`` the goal is absorbing for R_G: the step that ends the episode at the goal pays
1/(1 − γ), the discounted value of R_G's best reward (1) forever. The prior terms have the same best
reward (1), but a finished episode earns no more of them, while an idle excavator earns R_S ≈ 1 at every
step it keeps going (no infractions). So, with the bonus paid for R_G only, finishing the task forfeits up
to 1/(1 − γ) per enabled prior term: a reason not to finish, in the settings that did not finish
(docs/results/ch2_medium_12hz_20261218.md). ``goal_value`` > 0 adds ``goal_value · (w_D + w_S)`` on that
step, the same absorbing value for each enabled term; the step is one where the env terminates with
``info["success"]`` = 1 and no ``info["physics_failure"]``. At the ``medium`` budget this changed nothing
measurable, because those settings hardly ever reach the goal while training
(docs/results/ch2_absorbing_20261218.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxprior.core.ppo import Hook, StepData
from jaxprior.reward import kl_reward

#: The four reward settings of thesis Table 2.6: name -> (use R_D, use R_S).
SETTINGS = {
    "task": (False, False),
    "dynamic": (True, False),
    "safety": (False, True),
    "dynamic_safety": (True, True),
}


class RewardPriorHook(Hook):
    """Adds the learned dynamic and/or safety reward of a frozen expert prior to the env's task reward."""

    name = "prior"

    def __init__(self, prior: kl_reward.ExpertPrior, setting: str = "dynamic_safety", *,
                 dynamic_weight: float = 1.0, safety_weight: float = 1.0, goal_value: float = 0.0):
        if goal_value < 0:
            raise ValueError(f"RewardPriorHook: goal_value must be >= 0 (the absorbing value of one prior term), got {goal_value}")
        if setting not in SETTINGS:
            raise ValueError(f"RewardPriorHook: unknown reward setting {setting!r}; expected one of {sorted(SETTINGS)}")
        self.prior = prior
        self.dynamic_weight = float(dynamic_weight)
        self.safety_weight = float(safety_weight)
        use_d, use_s = SETTINGS[setting]
        self.setting = setting
        self.goal_value = float(goal_value)
        self.w_d = self.dynamic_weight if use_d else 0.0
        self.w_s = self.safety_weight if use_s else 0.0

    def state_for(self, setting: str) -> dict:
        """The hook state of ``setting`` (same tree as :meth:`init`'s, only the weights differ)."""
        if setting not in SETTINGS:
            raise ValueError(f"RewardPriorHook: unknown reward setting {setting!r}; expected one of {sorted(SETTINGS)}")
        use_d, use_s = SETTINGS[setting]
        weights = [self.dynamic_weight if use_d else 0.0, self.safety_weight if use_s else 0.0]
        return {"prior": self.prior, "weights": jnp.asarray(weights, jnp.float32)}

    def init(self, key, env):
        # Frozen: it is returned unchanged by ``update``; as state it is saved in every checkpoint.
        return self.state_for(self.setting)

    def init_carry(self, key, num_envs: int):
        return kl_reward.init_reward_windows(self.prior, num_envs)

    def reward(self, state, carry, step: StepData):
        prior, (w_d, w_s) = state["prior"], state["weights"]
        features = kl_reward.features_from_info(prior, step.info)
        increments = kl_reward.increments_from_info(prior, step.info)
        carry, r_d, r_s, kls = kl_reward.reward_step(prior, carry, features, increments, step.done)
        reward = w_d * r_d + w_s * r_s
        if self.goal_value:
            if "success" not in step.info:
                raise ValueError("RewardPriorHook(goal_value > 0) needs the env's per-step info['success'] (the "
                                 f"excavator's); this env's info has {sorted(step.info)}")
            at_goal = step.terminated * step.info["success"] * (1.0 - step.info.get("physics_failure", 0.0))
            reward = reward + self.goal_value * (w_d + w_s) * at_goal
        metrics = {"dynamic_reward": r_d, "safety_reward": r_s, **kls}
        if "bucket_goal_distance" in step.info:  # the goal error of Fig. 2.12a
            metrics["goal_distance"] = step.info["bucket_goal_distance"]
        return carry, reward, metrics

    def update(self, state, batch, key):
        return jax.tree.map(jax.lax.stop_gradient, state), {}
