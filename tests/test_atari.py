"""Atari 100k environment (jaxprior.envs.atari) and the random baseline (jaxprior.dart.random_baseline)."""

from __future__ import annotations

import json
import pickle

import ale_py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from jaxprior.core.config import ConfigError
from jaxprior.dart import random_baseline as rb
from jaxprior.envs.atari import AtariBatch, AtariConfig, AtariEnv, ale_games, key_to_seed, rom_path
from jaxprior.eval.atari_scores import GAMES as ATARI_100K_GAMES


def _pil64(frame: np.ndarray) -> np.ndarray:
    return np.asarray(Image.fromarray(frame).resize((64, 64), Image.Resampling.BILINEAR))


def _random_actions(n_actions: int, steps: int, num_envs: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, n_actions, size=(steps, num_envs))


def _play(batch: AtariBatch, actions: np.ndarray) -> list[tuple]:
    return [batch.step(a) for a in actions]


def _same(run_a: list[tuple], run_b: list[tuple]) -> bool:
    for (oa, ra, ta, ua, ia), (ob, rb_, tb, ub, ib) in zip(run_a, run_b, strict=True):
        if not (np.array_equal(oa, ob) and np.array_equal(ra, rb_) and np.array_equal(ta, tb) and np.array_equal(ua, ub)):
            return False
        if any(not np.array_equal(ia[k], ib[k]) for k in ia):
            return False
    return True


# ------------------------------------------------------------------------------------------- config


def test_bad_game_name_lists_the_ale_games_with_the_26():
    assert len(ATARI_100K_GAMES) == 26 and set(ATARI_100K_GAMES) <= set(ale_games())
    with pytest.raises(ConfigError) as err:
        AtariConfig(game="Pongg")
    msg = str(err.value)
    assert "game" in msg and "did you mean 'Pong'" in msg
    assert all(f"'{g}'" in msg for g in ATARI_100K_GAMES)
    with pytest.raises(ConfigError) as err:  # the benchmark's random baseline takes only the 26
        rb.random_baseline("Tetris", 1, progress=False)
    assert all(f"'{g}'" in str(err.value) for g in ATARI_100K_GAMES)
    with pytest.raises(ConfigError, match="num_envs"):
        AtariConfig(num_envs=0)


def test_every_game_has_a_bundled_rom():
    paths = [rom_path(g) for g in ATARI_100K_GAMES]
    assert all(p.is_file() and p.suffix == ".bin" for p in paths)
    assert rom_path("MsPacman").name == "ms_pacman.bin" and rom_path("UpNDown").name == "up_n_down.bin"
    assert len(set(paths)) == 26


# ------------------------------------------------------------------------------- shapes and actions


def test_obs_shape_dtype_and_minimal_action_sets():
    pong = AtariBatch(AtariConfig(game="Pong", num_envs=3))
    obs = pong.reset()
    assert obs.shape == (3, 64, 64, 3) and obs.dtype == np.uint8
    obs, reward, term, trunc, info = pong.step(np.array([0, 1, 2]))
    assert obs.shape == (3, 64, 64, 3) and obs.dtype == np.uint8
    assert reward.shape == (3,) and reward.dtype == np.float32
    assert term.dtype == np.bool_ and trunc.dtype == np.bool_ and term.shape == trunc.shape == (3,)
    assert info["final_obs"].shape == (3, 64, 64, 3) and info["lives"].dtype == np.int32
    assert pong.num_actions == 6
    assert AtariBatch(AtariConfig(game="Breakout")).num_actions == 4
    assert AtariBatch(AtariConfig(game="Pong", full_action_space=True)).num_actions == 18
    with pytest.raises(ValueError, match=r"\[0, 6\)"):
        pong.step(np.array([0, 6, 1]))
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        pong.step(np.array([0, 1]))


# --------------------------------------------------------------------------- frame skip and pooling


@pytest.mark.parametrize("game", ["MsPacman", "Seaquest"])
def test_frame_skip_and_max_pool_match_a_hand_stepped_ale(game):
    """Each agent step = 4 emulator frames with the reward summed; obs = max-pool of frames 3 and 4."""
    base = AtariConfig(game=game, noop_max=0, terminal_on_life_loss=False)
    iris_order = AtariBatch(base)  # resize each frame, then max (IRIS)
    dqn_order = AtariBatch(AtariConfig(game=game, noop_max=0, terminal_on_life_loss=False, pool_resized=False))
    ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)
    ale = ale_py.ALEInterface()
    ale.setFloat("repeat_action_probability", 0.0)
    ale.loadROM(str(rom_path(game)))
    ale.reset_game()
    acts = ale.getMinimalActionSet()

    assert np.array_equal(iris_order.reset()[0], _pil64(ale.getScreenRGB()))
    dqn_order.reset()
    flicker_steps = 0
    for a in _random_actions(len(acts), 80, 1, seed=1)[:, 0]:
        reward, frames = 0, []
        for _ in range(4):
            reward += ale.act(acts[a])
            frames.append(ale.getScreenRGB())
        assert not ale.game_over()
        obs1, r1, *_ = iris_order.step(np.array([a]))
        obs2, r2, *_ = dqn_order.step(np.array([a]))
        assert r1[0] == r2[0] == reward
        assert np.array_equal(obs1[0], np.maximum(_pil64(frames[2]), _pil64(frames[3])))
        assert np.array_equal(obs2[0], _pil64(np.maximum(frames[2], frames[3])))
        flicker_steps += not np.array_equal(obs1[0], _pil64(frames[3]))
    assert flicker_steps > 0  # the pooled frame differed from the last frame: the max-pool mattered


# ------------------------------------------------------------------------------------ episode ends


def test_life_loss_terminates_in_training_but_not_in_test_mode():
    train_cfg = AtariConfig(game="Breakout", seed=2)
    actions = _random_actions(4, 600, 1, seed=3)
    train_b, test_b = AtariBatch(train_cfg), AtariBatch(train_cfg.test_mode())
    train_b.reset(), test_b.reset()
    start_lives = int(train_b.current_info()["lives"][0])
    assert start_lives == 5
    train = _play(train_b, actions)
    test = _play(test_b, actions)

    lives = [int(s[4]["lives"][0]) for s in train]
    k = next(t for t, l in enumerate(lives) if l < start_lives)  # first life lost
    _, r, term, trunc, info = train[k]
    assert term[0] and not trunc[0] and not info["game_over"][0]
    # the game was not reset: lives stay down, frames keep counting, the game score keeps accumulating
    nxt = train[k + 1][4]
    assert nxt["lives"][0] == start_lives - 1
    assert nxt["game_frames"][0] > info["game_frames"][0]
    assert nxt["episode_length"][0] == 1 and nxt["game_length"][0] == info["game_length"][0] + 2  # +NOOP step
    assert info["episode_return"][0] == sum(s[1][0] for s in train[: k + 1])
    assert nxt["game_return"][0] >= info["game_return"][0]

    # test mode: same emulation up to the life loss, but no termination, and the episode goes on
    assert _same(train[:k], test[:k])
    t_obs, t_r, t_term, t_trunc, t_info = test[k]
    assert np.array_equal(t_info["final_obs"], info["final_obs"]) and t_r[0] == r[0]
    assert t_info["lives"][0] == start_lives - 1 and not t_term[0] and not t_trunc[0]
    assert test[k + 1][4]["episode_length"][0] == k + 2
    first_done = next(t for t, s in enumerate(test) if s[2][0] or s[3][0])
    assert test[first_done][4]["game_over"][0] and test[first_done][4]["lives"][0] == 0
    assert sum(1 for s in train[: first_done + 1] if s[2][0]) >= 1


def test_frame_cap_truncates_at_max_frames():
    b = AtariBatch(AtariConfig(game="Pong", noop_max=0).test_mode(max_frames=200))
    b.reset()
    run = _play(b, np.zeros((60, 1), np.int64))
    done = [t for t, s in enumerate(run) if s[3][0]]
    assert done[0] == 49  # 50 steps x 4 frames = 200 frames
    _, _, term, trunc, info = run[49]
    assert trunc[0] and not term[0] and info["game_frames"][0] == 200 and info["episode_length"][0] == 50
    assert run[50][4]["game_frames"][0] == 4 and run[50][4]["episode_length"][0] == 1  # a new game began


# ------------------------------------------------------------------------------ seeding and no-ops


def test_noop_starts_vary_initial_frames_across_envs_and_seeds():
    cfg = AtariConfig(game="Boxing", num_envs=8, seed=0)
    b = AtariBatch(cfg)
    obs = b.reset()
    frames = b.frame_numbers()
    assert ((frames >= 1) & (frames <= 30)).all()
    assert len(set(frames.tolist())) > 1
    assert len({o.tobytes() for o in obs}) == len(set(frames.tolist()))  # Boxing's frames differ per no-op count
    other = AtariBatch(AtariConfig(game="Boxing", num_envs=8, seed=1))
    other.reset()
    assert not np.array_equal(other.frame_numbers(), frames)
    none = AtariBatch(AtariConfig(game="Boxing", num_envs=2, noop_max=0))
    o = none.reset()
    assert (none.frame_numbers() == 0).all() and np.array_equal(o[0], o[1])


def test_same_seed_same_trajectory_different_seed_different():
    cfg = AtariConfig(game="Boxing", num_envs=2, seed=3)
    actions = _random_actions(18, 80, 2, seed=5)
    a, b = AtariBatch(cfg), AtariBatch(cfg)
    first = [a.reset()]
    run_a = _play(a, actions)
    assert np.array_equal(b.reset(), first[0])
    assert _same(run_a, _play(b, actions))
    c = AtariBatch(AtariConfig(game="Boxing", num_envs=2, seed=4))
    c.reset()
    assert not _same(run_a, _play(c, actions))
    # a used batch re-seeded with reset(seed) replays a fresh batch seeded the same way
    fresh = AtariBatch(AtariConfig(game="Boxing", num_envs=2, seed=11))
    assert np.array_equal(a.reset(seed=11), fresh.reset())
    assert _same(_play(a, actions), _play(fresh, actions))


def test_snapshot_restore_continues_identically():
    cfg = AtariConfig(game="Breakout", num_envs=2, seed=7)
    actions = _random_actions(4, 90, 2, seed=8)
    b = AtariBatch(cfg)
    b.reset()
    _play(b, actions[:40])
    snap = pickle.loads(pickle.dumps(b.snapshot()))
    after = _play(b, actions[40:])
    restored = AtariBatch(AtariConfig(game="Breakout", num_envs=2, seed=99))
    restored.reset()
    restored.restore(snap)
    assert _same(after, _play(restored, actions[40:]))
    with pytest.raises(ValueError, match="'game'"):
        AtariBatch(AtariConfig(game="Pong", num_envs=2)).restore(snap)


# ------------------------------------------------------------------------- compiled io_callback side


def test_io_callback_collection_in_a_jitted_scan_equals_stepping_the_host_batch():
    cfg = AtariConfig(game="Breakout", num_envs=2, seed=0)
    env = AtariEnv(cfg)
    calls = []
    host_step = env.batch.step

    def counting_step(actions):
        calls.append(np.asarray(actions).copy())
        return host_step(actions)

    env.batch.step = counting_step

    def policy(params, obs, key):
        return jax.random.randint(key, (obs.shape[0],), 0, params)

    steps = 60
    key = jax.random.PRNGKey(42)
    final, traj = env.collect(policy, env.action_size, key, steps)
    assert len(calls) == steps  # one host callback per batched step, not one per env
    assert traj.obs.shape == (steps, 2, 64, 64, 3) and traj.obs.dtype == jnp.uint8
    assert traj.action.shape == (steps, 2) and traj.reward.shape == (steps, 2)

    # the same trajectory from the host batch driven directly
    ref = AtariBatch(cfg)
    k_reset, _ = jax.random.split(key)
    assert np.array_equal(ref.reset(seed=key_to_seed(k_reset)), np.asarray(traj.obs[0]))
    actions = np.asarray(traj.action)
    for t in range(steps):
        obs, reward, term, trunc, info = ref.step(actions[t])
        assert np.array_equal(reward, np.asarray(traj.reward[t]))
        assert np.array_equal(term, np.asarray(traj.terminated[t]))
        assert np.array_equal(trunc, np.asarray(traj.truncated[t]))
        assert np.array_equal(info["lives"], np.asarray(traj.info["lives"][t]))
        assert np.array_equal(info["episode_return"], np.asarray(traj.info["episode_return"][t]))
        nxt = traj.obs[t + 1] if t + 1 < steps else final.obs
        assert np.array_equal(obs, np.asarray(nxt))

    # the rollout is one compiled scan with one io_callback inside
    fn = env.collect_fn(policy, steps)
    assert env.collect_fn(policy, steps) is fn  # cached per (policy_fn, steps)
    jaxpr = str(jax.make_jaxpr(fn)(env.action_size, key, final))
    assert "scan" in jaxpr and jaxpr.count("io_callback") == 1

    # continuing from the returned state works; re-using an old state is refused
    final2, traj2 = env.collect(policy, env.action_size, jax.random.PRNGKey(1), steps, final)
    assert np.array_equal(np.asarray(traj2.obs[0]), np.asarray(final.obs))
    with pytest.raises(Exception, match="stale state"):
        jax.block_until_ready(env.step(final, jnp.zeros((2,), jnp.int32)))
    with pytest.raises(ValueError, match="vmap"):
        batched = jax.tree.map(lambda x: x[None], final2)
        jax.vmap(env.step)(batched, jnp.zeros((1, 2), jnp.int32))


def test_jax_reset_is_deterministic_in_the_key():
    env = AtariEnv(AtariConfig(game="Boxing", num_envs=4))
    s1 = env.reset(jax.random.PRNGKey(3))
    f1 = env.batch.frame_numbers()
    s2 = env.reset(jax.random.key(3))  # typed key with the same bits
    assert np.array_equal(np.asarray(s1.obs), np.asarray(s2.obs)) and np.array_equal(env.batch.frame_numbers(), f1)
    env.reset(jax.random.PRNGKey(4))
    assert not np.array_equal(env.batch.frame_numbers(), f1)
    assert s2.obs.dtype == jnp.uint8 and s2.info["lives"].shape == (4,) and int(s2.tick) == env.batch.tick - 1


# ---------------------------------------------------------------------------------- random baseline


def _replay_random(game: str, seed: int, max_frames: int, episodes: int) -> tuple[list[float], list[list[int]]]:
    """Re-play random_baseline's documented randomness by hand; returns returns and lives per step."""
    b = AtariBatch(AtariConfig(game=game, num_envs=1, seed=seed).test_mode(max_frames=max_frames))
    rng = np.random.default_rng([seed, 1])
    b.reset()
    returns, lives, total, ep_lives = [], [], 0.0, []
    while len(returns) < episodes:
        _, r, term, trunc, info = b.step(rng.integers(b.num_actions, size=(1,)))
        total += float(r[0])
        ep_lives.append(int(info["lives"][0]))
        if term[0] or trunc[0]:
            returns.append(total)
            lives.append(ep_lives)
            total, ep_lives = 0.0, []
    return returns, lives


def test_random_baseline_returns_are_sums_of_step_rewards():
    out = rb.random_baseline("Pong", 2, 0, max_frames=2000, progress=False)
    assert out["game"] == "Pong" and out["episodes"] == 2 and len(out["returns"]) == 2
    assert out["truncated"] == [True, True] and out["frames"] == [2000, 2000]
    returns, _ = _replay_random("Pong", 0, 2000, 2)
    assert out["returns"] == returns and any(r != 0 for r in returns)
    assert out["mean_return"] == pytest.approx(np.mean(returns))
    assert out["env_steps"] == sum(out["lengths"])


def test_random_baseline_breakout_plays_all_lives_in_one_test_episode():
    out = rb.random_baseline("Breakout", 1, 4, progress=False)
    assert out["truncated"] == [False] and out["frames"][0] < 108_000
    returns, lives = _replay_random("Breakout", 4, 108_000, 1)
    assert out["returns"] == returns
    assert lives[0][0] == 5 and lives[0][-1] == 0  # every life lost inside the single test episode


def test_cli_prints_one_line_per_episode_and_a_json_summary(capsys):
    rc = rb.main(["--game", "Pong", "--episodes", "2", "--max-frames", "400", "--seed", "1", "--json", "--no-progress"])
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 4 and lines[0].startswith("Pong episode 1/2: return") and "episode 2/2" in lines[1]
    summary = json.loads(lines[-1])
    assert summary["game"] == "Pong" and summary["episodes"] == 2 and len(summary["returns"]) == 2
    assert summary["mean_return"] == pytest.approx(np.mean(summary["returns"]))
    rc = rb.main(["--game", "Pongg", "--episodes", "1", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "did you mean 'Pong'" in err and "UpNDown" in err and "Alien" in err
