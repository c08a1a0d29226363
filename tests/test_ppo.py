"""PPO: it learns (toy env fast, Brax inverted_pendulum slow), hooks run inside the compiled loop."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxprior.core.ppo import Hook, PPOConfig, make_train
from jaxprior.envs.toy import PointEnv

SMALL = dict(num_envs=16, rollout_length=16, num_minibatches=4, update_epochs=4, episode_length=50,
             learning_rate=3e-3, updates_per_chunk=5, eval_envs=8)


def _run_chunks(ppo, key, chunks):
    state = jax.jit(ppo.init)(key)
    history = []
    for _ in range(chunks):
        state, m = ppo.chunk(state, ppo.config.updates_per_chunk)
        history.append(jax.device_get(m))
    return state, {k: np.concatenate([h[k] for h in history]) for k in history[0]}


@pytest.mark.parametrize("discrete", [False, True])
def test_ppo_learns_point_env(discrete):
    cfg = PPOConfig(total_env_steps=16 * 16 * 40, **SMALL)
    ppo = make_train(cfg, PointEnv(discrete=discrete))
    state0 = jax.jit(ppo.init)(jax.random.PRNGKey(0))
    before = float(ppo.evaluate(state0, jax.random.PRNGKey(1))["eval_return"])
    state, _ = _run_chunks(ppo, jax.random.PRNGKey(0), 8)
    after = float(ppo.evaluate(state, jax.random.PRNGKey(1))["eval_return"])
    # the optimum is close to 50 (start within 0.1 of the origin after <= 10 steps); an untrained policy drifts
    assert after > 40.0, (before, after)
    assert after > before + 5.0, (before, after)


def test_train_is_one_pure_function_equal_to_chunks():
    cfg = PPOConfig(total_env_steps=16 * 16 * 10, **SMALL)
    ppo = make_train(cfg, PointEnv())
    state_a, m_a = jax.jit(ppo.train)(jax.random.PRNGKey(3))
    state_b, m_b = _run_chunks(ppo, jax.random.PRNGKey(3), 2)
    assert int(state_a.update_step) == 10 == int(state_b.update_step)
    for k in ("policy_loss", "value_loss", "episode_return"):
        np.testing.assert_allclose(m_a[k], m_b[k], rtol=1e-5, atol=1e-6)
    # and it vmaps over seeds: different seeds give different runs
    states, ms = jax.jit(jax.vmap(ppo.train))(jax.random.split(jax.random.PRNGKey(0), 2))
    assert ms["policy_loss"].shape == (2, 10)
    assert not np.allclose(ms["policy_loss"][0], ms["policy_loss"][1])


class BonusHook(Hook):
    """Adds +1 reward per step, counts steps per world in its carry, and fits a scalar to mean(obs[:,0])."""

    name = "bonus"

    def init(self, key, env):
        p = jnp.zeros(())
        self.opt = optax.sgd(0.5)
        return {"p": p, "opt": self.opt.init(p)}

    def init_carry(self, key, num_envs):
        return jnp.zeros((num_envs,), jnp.int32)

    def reward(self, state, carry, step):
        return carry + 1, jnp.ones_like(step.reward), {"distance": step.info["distance"]}

    def update(self, state, batch, key):
        target = jnp.mean(batch.obs[..., 0])
        loss_fn = lambda p: (p - target) ** 2  # noqa: E731
        g = jax.grad(loss_fn)(state["p"])
        upd, opt = self.opt.update(g, state["opt"], state["p"])
        p = optax.apply_updates(state["p"], upd)
        return {"p": p, "opt": opt}, {"loss": loss_fn(p)}


def test_hook_reward_carry_and_update_run_inside_the_compiled_loop():
    cfg = PPOConfig(total_env_steps=16 * 16 * 5, **SMALL)
    plain = make_train(cfg, PointEnv())
    hooked = make_train(cfg, PointEnv(), hooks=[BonusHook()])
    s_plain, m_plain = _run_chunks(plain, jax.random.PRNGKey(0), 1)
    s_hook, m_hook = _run_chunks(hooked, jax.random.PRNGKey(0), 1)
    # first iteration: identical env rollouts (same key, same init), reward shifted by exactly the bonus
    np.testing.assert_allclose(m_hook["reward"][0], m_plain["reward"][0] + 1.0, rtol=1e-6)
    np.testing.assert_allclose(m_hook["bonus/reward"], 1.0)
    assert "bonus/distance" in m_hook and "bonus/loss" in m_hook
    # the carry counted every step of every world
    np.testing.assert_array_equal(np.asarray(s_hook.hook_carries[0]), np.full(16, 5 * 16))
    assert float(s_hook.hook_states[0]["p"]) != 0.0  # its own learner was updated
    # scale_hook_rewards: reward_scale multiplies the whole learned reward, the hook's term included
    scaled = make_train(PPOConfig(total_env_steps=16 * 16 * 5, reward_scale=0.5, scale_hook_rewards=True, **SMALL),
                        PointEnv(), hooks=[BonusHook()])
    _, m_scaled = _run_chunks(scaled, jax.random.PRNGKey(0), 1)
    np.testing.assert_allclose(m_scaled["reward"][0], 0.5 * (m_plain["reward"][0] + 1.0), rtol=1e-6)


def test_config_checks():
    with pytest.raises(ValueError, match="must be divisible by num_minibatches"):
        make_train(PPOConfig(num_envs=3, rollout_length=5, num_minibatches=4), PointEnv())
    with pytest.raises(ValueError, match="hook names must be unique"):
        make_train(PPOConfig(**SMALL), PointEnv(), hooks=[BonusHook(), BonusHook()])


@pytest.mark.slow
@pytest.mark.xla_optimised  # its 117 updates of Brax physics, not its compilation, dominate (74 s vs > 240 s at level 0)
def test_ppo_learns_brax_inverted_pendulum():
    """The acceptance test of the core: Brax inverted_pendulum past a return of 800 (max 1000)."""
    import experiments
    from jaxprior.core.config import override
    from jaxprior.brax_ppo.experiment import build_ppo

    # 117 updates in 9 chunks of 13: one compiled chunk (a remainder chunk would compile a second program)
    cfg = override(experiments.get("ppo", "cpu"), ["ppo.total_env_steps=240000", "ppo.updates_per_chunk=13"])
    assert cfg.ppo.num_updates % cfg.ppo.updates_per_chunk == 0
    ppo = build_ppo(cfg)
    state = jax.jit(ppo.init)(jax.random.PRNGKey(cfg.seed))
    while int(state.update_step) < cfg.ppo.num_updates:
        n = min(cfg.ppo.updates_per_chunk, cfg.ppo.num_updates - int(state.update_step))
        state, metrics = ppo.chunk(state, n)
    result = jax.device_get(ppo.evaluate(state, jax.random.PRNGKey(1)))
    assert float(result["eval_return"]) > 800.0, result


class FrozenCriticNet:
    """ActorCritic whose critic is frozen by trainable_mask, with a post_update counting iterations."""

    def __init__(self):
        from jaxprior.core.networks import ActorCritic

        self.inner = ActorCritic(1)

    def init(self, key, obs_size):
        return {**self.inner.init(key, obs_size), "count": jnp.zeros(())}

    def apply(self, params, obs):
        return self.inner.apply(params, obs)

    def value(self, params, obs):
        return self.inner.value(params, obs)

    def trainable_mask(self, params):
        return {"actor": jax.tree.map(lambda _: True, params["actor"]),
                "critic": jax.tree.map(lambda _: False, params["critic"]), "count": False}

    def post_update(self, params, obs, key):
        assert obs.shape[:2] == (SMALL["rollout_length"], SMALL["num_envs"])
        return {**params, "count": params["count"] + 1}, {"count": params["count"] + 1}


def test_trainable_mask_freezes_leaves_bit_identically_and_post_update_runs():
    cfg = PPOConfig(total_env_steps=16 * 16 * 5, **SMALL)
    ppo = make_train(cfg, PointEnv(), network=FrozenCriticNet())
    s0 = jax.jit(ppo.init)(jax.random.PRNGKey(0))
    s1, m = ppo.chunk(s0, 5)
    for a, b in zip(jax.tree.leaves(s0.params["critic"]), jax.tree.leaves(s1.params["critic"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    moved = [not np.array_equal(np.asarray(a), np.asarray(b))
             for a, b in zip(jax.tree.leaves(s0.params["actor"]), jax.tree.leaves(s1.params["actor"]))]
    assert any(moved)
    assert float(s1.params["count"]) == 5.0
    np.testing.assert_array_equal(np.asarray(m["net/count"]), [1, 2, 3, 4, 5])


def test_stagger_starts_spreads_time_limit_resets():
    from jaxprior.core.env import vec_step

    def first_reset_steps(stagger):
        cfg = PPOConfig(num_envs=64, rollout_length=4, num_minibatches=4, episode_length=20, stagger_starts=stagger)
        ppo = make_train(cfg, PointEnv())
        state = jax.jit(ppo.init)(jax.random.PRNGKey(0))
        w, first = state.worlds, np.full(64, -1)
        step = jax.jit(lambda w: vec_step(ppo.env, w, jnp.zeros((64, 2)), episode_length=20))
        for t in range(20):
            w, so = step(w)
            done = np.asarray(so.done) > 0
            first[(first < 0) & done] = t
        return np.asarray(state.worlds.steps), first, state

    s0, f0, a = first_reset_steps(False)
    s1, f1, b = first_reset_steps(True)
    assert (s0 == 0).all() and (f0 == 19).all()  # every world resets at the same step
    assert s1.min() >= 0 and s1.max() < 20 and len(np.unique(s1)) > 10
    np.testing.assert_array_equal(f1, 19 - s1)  # the first episode is shortened by its random start
    # the switch changes nothing else: same params and env states
    for x, y in zip(jax.tree.leaves((a.params, a.worlds.env)), jax.tree.leaves((b.params, b.worlds.env))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_value_learning_rate_steps_the_critic_at_its_own_rate():
    """Thesis ch. 2: actor 3e-4, critic 1e-3. Adam's first step moves each parameter by its step size."""
    from jaxprior.core.ppo import make_optimizer

    params = {"actor": {"w": jnp.ones(3)}, "critic": {"w": jnp.ones(2)}}
    grads = jax.tree.map(lambda x: 0.01 * jnp.ones_like(x), params)
    opt = make_optimizer(PPOConfig(learning_rate=3e-4, value_learning_rate=1e-3))
    updates, _ = opt.update(grads, opt.init(params), params)
    assert np.allclose(updates["actor"]["w"], -3e-4, rtol=1e-2) and np.allclose(updates["critic"]["w"], -1e-3, rtol=1e-2)
    shared = make_optimizer(PPOConfig(learning_rate=3e-4))
    updates, _ = shared.update(grads, shared.init(params), params)
    assert np.allclose(updates["critic"]["w"], -3e-4, rtol=1e-2)
    with pytest.raises(ValueError, match="critic"):
        make_optimizer(PPOConfig(value_learning_rate=1e-3)).init({"net": jnp.ones(2)})
