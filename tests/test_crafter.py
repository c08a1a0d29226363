"""Tests of jaxprior.envs.crafter (host batch, io_callback collection), the Crafter score of
jaxprior.eval.crafter_score and the Crafter random baseline of jaxprior.dart.random_baseline.

Worlds are 16x16 cells (``area=16``) so that crafter's world generation stays cheap (~0.05 s a reset),
and episodes are cut at ``length=5`` steps so that auto-resets happen within a few steps.
"""

from __future__ import annotations

import crafter
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxprior.core.config import ConfigError
from jaxprior.dart.random_baseline import crafter_random_baseline as random_baseline
from jaxprior.envs.crafter import ACTIONS, CrafterBatch, CrafterConfig, CrafterEnv, env_seed
from jaxprior.envs.host_emulator import Trajectory, key_to_seed
from jaxprior.eval.crafter_score import (
    ACHIEVEMENTS,
    crafter_score,
    finished_episodes,
    score_from_episodes,
    success_rates,
)

CFG = CrafterConfig(num_envs=2, area=16, length=5, seed=3)
ACTION_SEQ = np.array([[5, 3], [1, 5], [5, 5], [4, 2], [5, 0], [3, 5], [5, 1]], np.int64)  # (7, 2)


def _random_policy(params, obs, key):
    return jax.random.randint(key, (obs.shape[0],), 0, len(ACTIONS))


@pytest.fixture(scope="module")
def host_run():
    """A host batch reset and stepped through ACTION_SEQ (crosses one auto-reset at step 5)."""
    batch = CrafterBatch(CFG)
    first = batch.reset()
    steps = [batch.step(a) for a in ACTION_SEQ]
    return batch, first, steps


@pytest.fixture(scope="module")
def collected():
    env = CrafterEnv(CFG)
    key = jax.random.key(11)
    final, traj = env.collect(_random_policy, None, key, 8)
    return env, key, final, traj


# ------------------------------------------------------------------------------------------ score


def test_score_formula_known_values():
    assert len(ACHIEVEMENTS) == 22 and len(set(ACHIEVEMENTS)) == 22
    # The env's achievement vectors follow crafter's order; the score's names must be that order.
    assert tuple(crafter.constants.achievements) == ACHIEVEMENTS
    assert float(crafter_score(np.zeros(22))) == 0.0
    np.testing.assert_allclose(float(crafter_score(np.full(22, 100.0))), 100.0, rtol=1e-5)
    one = np.zeros(22)
    one[ACHIEVEMENTS.index("collect_diamond")] = 100.0
    np.testing.assert_allclose(float(crafter_score(one)), 101.0 ** (1 / 22) - 1, rtol=1e-5)  # ≈ 0.2334
    # A geometric-type mean: equal rates give that rate back; batched over leading axes; jit-able.
    rates = jnp.stack([jnp.full(22, 7.0), jnp.asarray(one), jnp.linspace(0.0, 100.0, 22)])
    got = jax.jit(crafter_score)(rates)
    want = np.expm1(np.mean(np.log1p(np.asarray(rates, np.float64)), axis=-1))
    assert got.shape == (3,)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5)
    np.testing.assert_allclose(float(got[0]), 7.0, rtol=1e-5)
    # The score lies below the arithmetic mean of the rates (it rewards breadth).
    assert float(got[2]) < 50.0
    with pytest.raises(ValueError, match="22 achievements"):
        crafter_score(np.zeros(21))


def test_score_from_episode_sets():
    episodes = [{"collect_wood"}, {"collect_wood", "wake_up"}, set(), {"wake_up", "collect_drink"}]
    rates = success_rates(episodes)
    assert rates[ACHIEVEMENTS.index("collect_wood")] == 50.0
    assert rates[ACHIEVEMENTS.index("wake_up")] == 50.0
    assert rates[ACHIEVEMENTS.index("collect_drink")] == 25.0
    assert rates.sum() == 125.0
    out = score_from_episodes(episodes)
    want = np.expm1((2 * np.log(51.0) + np.log(26.0)) / 22)
    np.testing.assert_allclose(out["score"], want, rtol=1e-5)
    assert out["episodes"] == 4 and out["success_rates"]["collect_wood"] == 50.0
    matrix = np.zeros((4, 22), bool)
    for e, names in enumerate(episodes):
        for n in names:
            matrix[e, ACHIEVEMENTS.index(n)] = True
    assert score_from_episodes(matrix)["score"] == out["score"]
    with pytest.raises(ValueError, match="unknown achievement 'collect_gold'"):
        success_rates([{"collect_gold"}])
    with pytest.raises(ValueError, match="no episodes"):
        success_rates([])


def test_finished_episodes_picks_last_steps():
    done = np.array([[False, True], [True, False], [False, True]])
    ach = np.zeros((3, 2, 22), bool)
    ach[0, 1, 0] = ach[1, 0, 1] = ach[2, 1, 2] = True
    ach[2, 0, 5] = True  # an unfinished episode: must not be counted
    rows = finished_episodes(done, ach)
    assert rows.shape == (3, 22)
    np.testing.assert_array_equal(np.argwhere(rows), [[0, 0], [1, 1], [2, 2]])


# ------------------------------------------------------------------------------------------ host batch


def test_config_and_action_validation(host_run):
    with pytest.raises(ConfigError, match="num_envs"):
        CrafterConfig(num_envs=0)
    batch, _, _ = host_run
    assert batch.num_actions == 17 and batch.action_meanings == list(ACTIONS)
    with pytest.raises(ValueError, match=r"\[0, 17\)"):
        batch.check_actions(np.array([0, 17]))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        batch.check_actions(np.array([0]))


def test_host_shapes_dtypes_and_auto_reset(host_run):
    _, first, steps = host_run
    assert first.shape == (2, 64, 64, 3) and first.dtype == np.uint8
    assert not np.array_equal(first[0], first[1])  # two different worlds
    for t, (obs, reward, term, trunc, info) in enumerate(steps, start=1):
        assert obs.shape == (2, 64, 64, 3) and obs.dtype == np.uint8
        assert reward.shape == (2,) and reward.dtype == np.float32
        assert term.dtype == trunc.dtype == np.bool_
        assert info["achievements"].shape == (2, 22) and info["achievements"].dtype == np.bool_
        assert info["inventory"].shape == (2, 16) and info["inventory"].dtype == np.int32
        assert info["final_obs"].shape == (2, 64, 64, 3)
        length = t if t <= 5 else t - 5
        np.testing.assert_array_equal(info["episode_length"], [length, length])
        np.testing.assert_array_equal(trunc, [t == 5, t == 5])
        assert not term.any()  # no death within 5 steps from full health
        if t != 5:
            np.testing.assert_array_equal(obs, info["final_obs"])
    # At the step limit the returned obs is the next episode's first frame, not the last frame.
    obs5, _, _, _, info5 = steps[4]
    assert not np.array_equal(obs5[0], info5["final_obs"][0])
    # Episode return = sum of the episode's rewards.
    np.testing.assert_allclose(info5["episode_return"], sum(s[1] for s in steps[:5]), rtol=1e-6)


def test_host_matches_crafter_env_replay(host_run):
    """Env 0 of the batch is exactly crafter.Env(seed=env_seed(3, 0)), auto-reset included."""
    batch, first, steps = host_run
    assert batch.achievements == ACHIEVEMENTS
    assert batch.env_seeds == [env_seed(3, 0), env_seed(3, 1)] and batch.env_seeds[0] != batch.env_seeds[1]
    ref = crafter.Env(area=(16, 16), size=(64, 64), length=5, seed=env_seed(3, 0))
    np.testing.assert_array_equal(ref.reset(), first[0])
    for t, (obs, reward, _, _, info) in enumerate(steps):
        o, r, done, cinfo = ref.step(int(ACTION_SEQ[t, 0]))
        np.testing.assert_array_equal(o, info["final_obs"][0])
        assert reward[0] == np.float32(r)
        assert done == (t == 4)
        unlocked = [cinfo["achievements"][n] > 0 for n in ACHIEVEMENTS]
        np.testing.assert_array_equal(info["achievements"][0], unlocked)
        assert info["inventory"][0, 0] == cinfo["inventory"]["health"]
        if done:
            np.testing.assert_array_equal(ref.reset(), obs[0])


def test_seed_determinism():
    a, b, c = CrafterBatch(CFG), CrafterBatch(CFG), CrafterBatch(CrafterConfig(num_envs=2, area=16, length=5))
    oa, ob, oc = a.reset(), b.reset(), c.reset()
    np.testing.assert_array_equal(oa, ob)
    assert not np.array_equal(oa, oc)
    for act in ACTION_SEQ[:3]:
        xa, xb = a.step(act), b.step(act)
        np.testing.assert_array_equal(xa[0], xb[0])
        np.testing.assert_array_equal(xa[1], xb[1])
    # reset(seed=...) re-seeds: batch c re-seeded with 3 replays batch a's first worlds.
    np.testing.assert_array_equal(c.reset(seed=3), oa)


def test_snapshot_restore_continues_identically():
    batch = CrafterBatch(CFG)
    batch.reset()
    batch.step(ACTION_SEQ[0])
    batch.step(ACTION_SEQ[1])
    snap = batch.snapshot()
    ahead = [batch.step(a) for a in ACTION_SEQ[2:6]]  # crosses the auto-reset
    other = CrafterBatch(CrafterConfig(num_envs=2, area=16, length=5, seed=99))
    obs0 = other.restore(snap)
    assert obs0.shape == (2, 64, 64, 3) and other.tick == snap["tick"]
    again = [other.step(a) for a in ACTION_SEQ[2:6]]
    for x, y in zip(ahead, again):
        for u, v in zip(x[:4], y[:4]):
            np.testing.assert_array_equal(u, v)
        np.testing.assert_array_equal(x[4]["achievements"], y[4]["achievements"])
    with pytest.raises(ValueError, match="'length'"):
        CrafterBatch(CrafterConfig(num_envs=2, area=16, length=6)).restore(snap)


# ------------------------------------------------------------------------------------------ JAX side


def test_collect_in_jit_matches_host_batch(collected):
    env, key, final, traj = collected
    assert isinstance(traj, Trajectory)
    assert traj.obs.shape == (8, 2, 64, 64, 3) and traj.obs.dtype == jnp.uint8
    assert traj.action.shape == (8, 2) and traj.action.dtype == jnp.int32
    assert traj.info["achievements"].shape == (8, 2, 22)
    assert int(jnp.min(traj.action)) >= 0 and int(jnp.max(traj.action)) < 17
    # Replay the collected actions on a fresh host batch seeded as CrafterEnv.collect seeds it.
    k_reset, _ = jax.random.split(key)
    host = CrafterBatch(CFG)
    obs = host.reset(seed=key_to_seed(k_reset))
    actions = np.asarray(traj.action)
    for t in range(8):
        np.testing.assert_array_equal(np.asarray(traj.obs[t]), obs)
        obs, reward, term, trunc, info = host.step(actions[t])
        np.testing.assert_array_equal(np.asarray(traj.reward[t]), reward)
        np.testing.assert_array_equal(np.asarray(traj.terminated[t]), term)
        np.testing.assert_array_equal(np.asarray(traj.truncated[t]), trunc)
        for name in ("episode_return", "episode_length", "achievements"):
            np.testing.assert_array_equal(np.asarray(traj.info[name][t]), info[name])
    np.testing.assert_array_equal(np.asarray(final.obs), obs)
    np.testing.assert_array_equal(np.asarray(traj.truncated[4]), [True, True])  # length-5 limit, auto-reset
    assert int(final.tick) == env.batch.tick


def test_collect_continues_and_rejects_stale_state(collected):
    env, _, final, _ = collected
    nxt, traj2 = env.collect(_random_policy, None, jax.random.key(5), 8, state=final)
    # Continuing the same episodes: lengths carry on from the previous rollout (8 steps = 5 + 3).
    np.testing.assert_array_equal(np.asarray(traj2.info["episode_length"][0]), [4, 4])
    np.testing.assert_array_equal(np.asarray(traj2.obs[0]), np.asarray(final.obs))
    assert int(nxt.tick) == env.batch.tick
    with pytest.raises(Exception, match="stale state"):
        jax.block_until_ready(env.step(final, jnp.zeros((2,), jnp.int32)))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(nxt, jnp.zeros((3,), jnp.int32))


# ------------------------------------------------------------------------------------------ baseline


def test_random_baseline_reports_consistent_figures():
    r = random_baseline(2, seed=4, length=30, area=16)
    assert r["episodes"] == 2 and len(r["returns"]) == len(r["lengths"]) == len(r["achievements"]) == 2
    assert all(1 <= n <= 30 for n in r["lengths"]) and r["env_steps"] == sum(r["lengths"])
    for ret, names, trunc, n in zip(r["returns"], r["achievements"], r["truncated"], r["lengths"]):
        assert set(names) <= set(ACHIEVEMENTS)
        assert trunc == (n == 30)
        # Return = one per unlocked achievement + (health change)/10, health within [0, 9].
        assert -0.9 - 1e-5 <= ret - len(names) <= 1e-5
    assert r["score"] == pytest.approx(score_from_episodes([set(a) for a in r["achievements"]])["score"])
    again = random_baseline(2, seed=4, length=30, area=16)
    assert again["returns"] == r["returns"] and again["achievements"] == r["achievements"]
    with pytest.raises(ValueError, match="episodes must be a positive int"):
        random_baseline(0)
