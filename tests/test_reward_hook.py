"""The learned-reward hook inside the compiled PPO loop equals the offline reward of the same features."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxprior.core.ppo import PPOConfig, make_train
from jaxprior.core.env import EnvState
from jaxprior.reward import kl_reward, models
from jaxprior.reward.hook import RewardPriorHook
from jaxprior.envs.excavator.events import SAFETY_INPUTS


class FeatureEnv:
    """1-D point env whose info carries the excavator's dynamic features and counter increments.

    power/torque/fuel follow the action magnitude; an 'equipment collision' fires when |x| > 1.
    """

    observation_size = 1
    action_size = 1
    discrete = False

    def reset(self, key):
        x = jax.random.uniform(key, (), minval=-0.5, maxval=0.5)
        return EnvState(inner=x, obs=x[None], reward=jnp.zeros(()), terminated=jnp.zeros(()), info=self._info(x, 0.0))

    def _info(self, x, a):
        info = {"engine_avg_power_pct": 15.0 + 30.0 * jnp.abs(a), "engine_torque_avg_pct": 30.0 + 30.0 * jnp.abs(a),
                "fuel_rate_avg_lph": 8.0 + 10.0 * jnp.abs(a)}
        for name in SAFETY_INPUTS:
            info[name] = jnp.where((name == "equipment_collisions") & (jnp.abs(x) > 1.0), 1.0, 0.0)
        return info

    def step(self, state, action):
        a = jnp.clip(action[0], -1, 1)
        x = state.inner + 0.2 * a
        return EnvState(inner=x, obs=x[None], reward=-jnp.abs(x), terminated=jnp.zeros(()), info=self._info(x, a))


@pytest.fixture(scope="module")
def prior():
    rng = np.random.default_rng(0)
    # "expert" sessions: calm features, no infractions
    feats = np.stack([15 + rng.normal(0, 1, 400), 30 + rng.normal(0, 1, 400), 8 + rng.normal(0, 0.5, 400)], -1)
    inputs, targets = models.make_windows(feats.astype(np.float32), 32, features=models.DynamicsVAEConfig().features)
    dyn_cfg, inf_cfg = models.DynamicsVAEConfig(), models.InfractionVAEConfig()
    dyn, _ = models.train_dynamics_vae((inputs, targets), key=jax.random.PRNGKey(0), epochs=2, batch_size=32, lr=3e-3, config=dyn_cfg)
    safety = np.zeros((400, 5), np.float32)
    inf, _ = models.train_infraction_vae(safety, key=jax.random.PRNGKey(1), epochs=2, batch_size=32, lr=3e-3, config=inf_cfg)
    return kl_reward.build_expert_prior(dyn, inf, inputs, safety, dyn_config=dyn_cfg, inf_config=inf_cfg)


def test_hook_reward_matches_offline_reward_and_settings_switch_terms(prior):
    cfg = PPOConfig(num_envs=4, rollout_length=40, num_minibatches=2, update_epochs=1, episode_length=1000,
                    total_env_steps=4 * 40, updates_per_chunk=1)
    results = {}
    # one PPO and one compiled iteration for all four settings: the setting is data in the hook state
    hook = RewardPriorHook(prior, "dynamic_safety")
    ppo = make_train(cfg, FeatureEnv(), hooks=[hook])
    fresh = jax.jit(ppo.init)(jax.random.PRNGKey(0))
    for setting in ("task", "dynamic", "safety", "dynamic_safety"):
        state = fresh.replace(hook_states=(hook.state_for(setting),))
        _, m = ppo.chunk(state, 1)
        results[setting] = jax.device_get(m)
    assert list(ppo.compiled_chunks()) == [1] and ppo.compiled_chunks()[1]._cache_size() == 1
    np.testing.assert_array_equal(np.asarray(hook.init(None, None)["weights"]), [1.0, 1.0])
    # same seed -> same rollout in every setting; the added reward is exactly the enabled terms
    task = results["task"]["reward"][0]
    d, s = results["task"]["prior/dynamic_reward"][0], results["task"]["prior/safety_reward"][0]
    np.testing.assert_allclose(results["dynamic"]["reward"][0], task + d, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(results["safety"]["reward"][0], task + s, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(results["dynamic_safety"]["reward"][0], task + d + s, rtol=1e-5, atol=1e-6)
    assert results["task"]["prior/reward"][0] == 0.0
    for k in ("prior/dynamic_reward", "prior/safety_reward"):
        assert -1.0 <= results["dynamic_safety"][k][0] <= 1.0


def test_online_rewards_equal_offline_windows(prior):
    """The carry-based rewards on a feature stream equal dynamic_reward on the explicit 32-step windows."""
    feats = jnp.stack([jnp.linspace(10, 20, 60), jnp.linspace(25, 35, 60), jnp.linspace(7, 9, 60)], -1)
    carry = kl_reward.init_reward_windows(prior, 1)
    # one compiled step, as inside PPO (called eagerly, its ops would compile one by one: ~25 s)
    step = jax.jit(lambda carry, f: kl_reward.reward_step(prior, carry, f, jnp.zeros((1, 5)), jnp.zeros((1,))))
    online = []
    for t in range(60):
        carry, r_d, _, _ = step(carry, feats[t][None])
        online.append(float(r_d[0]))
    windows = np.stack([np.asarray(feats[t - 31 : t + 1]) for t in range(31, 60)])
    offline = np.asarray(kl_reward.dynamic_reward(prior, jnp.asarray(windows)))
    np.testing.assert_allclose(online[31:], offline, rtol=1e-4, atol=1e-5)


def test_unknown_setting_is_rejected(prior):
    with pytest.raises(ValueError, match="dynamic_safety"):
        RewardPriorHook(prior, "both")
    with pytest.raises(ValueError, match="unknown reward setting 'neither'"):
        RewardPriorHook(prior, "task").state_for("neither")


def test_goal_value_pays_each_enabled_term_on_the_goal_step_only(prior):
    """goal_value makes the goal absorbing for the prior terms: goal_value x (w_D + w_S) on a step that
    terminates at the goal; nothing on a step that terminates otherwise (time out, physics failure) or not at all."""
    from jaxprior.core.ppo import StepData

    env = FeatureEnv()
    info = jax.vmap(lambda a: env._info(jnp.zeros(()), a))(jnp.zeros(4))
    info["success"] = jnp.asarray([1.0, 1.0, 0.0, 1.0])
    info["physics_failure"] = jnp.asarray([0.0, 1.0, 0.0, 0.0])
    step = StepData(obs=jnp.zeros((4, 1)), action=jnp.zeros((4, 1)), next_obs=jnp.zeros((4, 1)), reward=jnp.zeros(4),
                    terminated=jnp.asarray([1.0, 1.0, 1.0, 0.0]), done=jnp.asarray([1.0, 1.0, 1.0, 0.0]), info=info)
    plain, absorbing = RewardPriorHook(prior, "task"), RewardPriorHook(prior, "task", goal_value=100.0)
    carry = plain.init_carry(None, 4)
    for setting, terms in (("task", 0), ("dynamic", 1), ("safety", 1), ("dynamic_safety", 2)):
        _, r0, _ = plain.reward(plain.state_for(setting), carry, step)
        _, r1, _ = absorbing.reward(absorbing.state_for(setting), carry, step)
        np.testing.assert_allclose(np.asarray(r1 - r0), [100.0 * terms, 0.0, 0.0, 0.0], atol=1e-4)
    del info["success"]
    with pytest.raises(ValueError, match=r"needs the env's per-step info\['success'\]"):
        absorbing.reward(absorbing.state_for("safety"), carry, step)
    with pytest.raises(ValueError, match="goal_value must be >= 0"):
        RewardPriorHook(prior, "task", goal_value=-1.0)
