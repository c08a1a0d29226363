"""DART trainer (jaxprior.dart.replay / agent / experiment / cli): replay segments, the full epoch loop with every
phase, exact resume, run-dir refusals, eval.csv, the attention map and config errors. One tiny agent is compiled
once per module."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.dart import PRESETS
from jaxprior.core.config import ConfigError, override
from jaxprior.core.driver import RunDirError
from jaxprior.core.reporting import read_metrics
from jaxprior.dart import cli, experiment
from jaxprior.dart import replay as rb
from jaxprior.dart.agent import DartAgent
from jaxprior.eval.metrics import load_scores_csv

# its collection, imagination and evaluation run long enough that LLVM level 1 (tests/conftest.py) beats level 0:
# this file alone on the idle 2-core machine, 2026-12-17: 75 s vs 79 s
XLA_OPTIMISED = True
EPOCHS = 2
TEST_SETTINGS = [
    f"epochs={EPOCHS}", "collect_steps=64", "num_envs=2", "tokenizer_start=0", "world_model_start=0",
    "actor_critic_start=1", "tokenizer_steps=3", "world_model_steps=4", "actor_critic_steps=2",
    "eval_episodes=2", "eval_max_frames=160", "eval_chunk=40", "checkpoint_every=1", "tensorboard=false", "xla_fast_compile=true",
    # the replay holds what the runs collect (2 x 64 steps per stream; the cpu preset's 12 x 64 slots would mostly
    # stay empty, yet be encoded by the token cache and written by every checkpoint)
    f"collect_epochs={EPOCHS}",
    # the token cache is filled in chunks of 5 slots per stream, the last one clamped (128 = 25 x 5 + 3)
    "encode_batch=10",
    # a smaller tokenizer than 'tiny' keeps the compile short; shapes (64x64 -> K = 16) are unchanged
    "tokenizer.base_channels=4", "tokenizer.norm_groups=2", "tokenizer.attn_resolutions=()",
    "tokenizer.perceptual_weight=0", "world_model.batch_size=4", "policy.batch_size=4",
    "world_model.num_layers=1", "policy.num_layers=1",
]


def _config(game, overrides):
    """The cpu preset with ``game`` (None: the preset's) and the overrides, as ``jaxprior dart train`` builds it."""
    return override(PRESETS["cpu"](), ([f"game={game}"] if game else []) + list(overrides))


def test_replay_add_and_sample_never_mix_episodes():
    n, cap = 2, 12
    rep = rb.init(n, cap, (2, 2, 3))
    t = 8
    # frame value encodes (stream, absolute time) so samples can be traced back
    def batch(t0):
        times = np.arange(t0, t0 + t)
        frames = np.zeros((t, n, 2, 2, 3), np.uint8)
        frames[..., 0] = (times[:, None] % 256)[..., None, None]
        frames[..., 1] = np.arange(n)[None, :, None, None]
        ends = np.zeros((t, n), bool)
        ends[2, 0] = ends[5, 1] = True  # stream 0 ends at t0+2, stream 1 at t0+5
        return frames, np.ones((t, n), np.int32), np.ones((t, n), np.float32), ends, np.zeros((t, n), bool)

    add = jax.jit(rb.add)
    rep = add(rep, *batch(0))
    rep = add(rep, *batch(8))  # 16 steps > capacity 12: the 4 oldest are overwritten
    assert int(rep.count) == 16 and int(rb.size(rep)) == cap
    assert rep.frames.shape == (n, cap, 2, 2, 3) and rep.actions.shape == (n, cap)
    np.testing.assert_array_equal(np.asarray(rep.next_episode), [2, 2])
    # episode of stream 0: times 0-2 -> 0, 3-10 -> 1, 11-15 -> 2
    slot = 11 % cap
    assert int(rep.episode[0, slot]) == 2 and int(rep.time[0, slot]) == 11

    key = jax.random.PRNGKey(0)
    seg = jax.jit(rb.sample_segments, static_argnums=(2, 3))(rep, key, 64, 5)
    ctx = jax.jit(rb.sample_context, static_argnums=(2, 3))(rep, key, 64, 5)
    frames_fn = jax.jit(rb.sample_frames, static_argnums=2)
    assert frames_fn(rep, key, 7).shape == (7, 2, 2, 3)
    assert seg.frames.shape == (64, 5, 2, 2, 3) and seg.mask.shape == (64, 5)
    ep_of = np.asarray(rep.episode)
    tm = np.asarray(rep.time)
    for s, first in ((seg, True), (ctx, False)):
        f = np.asarray(s.frames)
        m = np.asarray(s.mask)
        times, streams = f[..., 0, 0, 0].astype(int), f[..., 0, 0, 1].astype(int)
        ref = 0 if first else -1
        assert m[:, ref].all()  # the reference step is always valid
        for b in range(f.shape[0]):
            st = streams[b, ref]
            ref_ep = ep_of[st, times[b, ref] % cap]
            for j in np.flatnonzero(m[b]):
                assert streams[b, j] == st  # one stream per segment
                assert ep_of[st, times[b, j] % cap] == ref_ep  # valid steps all in the reference episode
                assert tm[st, times[b, j] % cap] == times[b, j]  # and still present
            # valid steps are consecutive in time
            vt = times[b][m[b]]
            assert np.all(np.diff(vt) == 1)
        # masked steps happen (episode boundaries / buffer edges exist in the data)
        assert not m.all()
    # world-model padding follows the valid steps; contexts are masked only before their valid part
    sm = np.asarray(seg.mask)
    assert np.all(np.diff(sm.astype(int), axis=1) <= 0)
    cm = np.asarray(ctx.mask)
    assert np.all(np.diff(cm.astype(int), axis=1) >= 0)


@pytest.fixture(scope="module")
def cfg():
    return override(PRESETS["cpu"](), TEST_SETTINGS)


@pytest.fixture(scope="module")
def agent(cfg):
    return DartAgent(cfg)


@pytest.fixture(scope="module")
def runs(cfg, agent, tmp_path_factory):
    full_dir = tmp_path_factory.mktemp("full")
    full = experiment.train(cfg, full_dir, agent=agent, show_progress=False)
    part_dir = tmp_path_factory.mktemp("part")
    short = override(cfg, [f"epochs={EPOCHS - 1}"])
    experiment.train(short, part_dir, agent=agent, show_progress=False)
    resumed = experiment.train(cfg, part_dir, resume=True, agent=agent, show_progress=False)
    return full_dir, full, part_dir, resumed


def test_full_loop_runs_every_phase_and_writes_outputs(runs, cfg):
    full_dir, full, _, _ = runs
    rows = read_metrics(full_dir / "metrics.jsonl")
    assert [r["step"] for r in rows] == list(range(1, EPOCHS + 1))
    for key in ("tokenizer/total", "world_model/loss", "world_model/token_loss", "actor_critic/loss",
                "actor_critic/entropy"):
        vals = [r[key] for r in rows if key in r]
        assert vals and all(np.isfinite(vals)), key
    assert "actor_critic/loss" not in rows[0] and "actor_critic/loss" in rows[1]  # starts after epoch 1
    assert full["env_steps"] == EPOCHS * 64 * 2 and rows[-1]["env_steps"] == EPOCHS * 64 * 2
    table = load_scores_csv(full_dir / "eval.csv")
    assert table.games == ("Pong",) and table.seeds["Pong"] == (str(cfg.seed),)
    assert cfg.eval_max_frames < 108_000  # test-sized: its score is flagged as capped, never passed off as Atari 100k
    assert [v for _, v in table.off_protocol] == [f"capped_{cfg.eval_max_frames}_frames"]
    assert "Not an Atari 100k score" in (full_dir / "report.md").read_text()
    score = float(table.scores["Pong"][0])
    assert score == pytest.approx(np.mean(full["eval_returns"]))
    assert len(full["eval_returns"]) == 2 and all(-21 <= s <= 21 for s in full["eval_returns"])
    assert (full_dir / "report.md").read_text().count("world_model/loss") == 1
    assert (full_dir / "losses.png").stat().st_size > 1000


def test_resume_is_exact(runs):
    _, full, part_dir, resumed = runs
    assert resumed["resumed_from"] == EPOCHS - 1
    a, b = full["state"], resumed["state"]
    for name in ("tokenizer", "world_model", "policy", "replay", "key", "mem", "env_steps"):
        la, lb = jax.tree.leaves(getattr(a, name)), jax.tree.leaves(getattr(b, name))
        assert len(la) == len(lb)
        for x, y in zip(la, lb):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)
    assert full["eval_returns"] == resumed["eval_returns"]
    rows_full = read_metrics(runs[0] / "metrics.jsonl")
    rows_res = read_metrics(part_dir / "metrics.jsonl")
    assert len(rows_full) == len(rows_res) == EPOCHS
    for ra, rb_ in zip(rows_full, rows_res):
        ka = {k: v for k, v in ra.items() if not k.startswith("time/")}
        kb = {k: v for k, v in rb_.items() if not k.startswith("time/")}
        assert ka.keys() == kb.keys()
        for k in ka:
            assert ka[k] == pytest.approx(kb[k], rel=1e-6, abs=1e-6, nan_ok=True), k


def test_world_model_loss_falls_on_replayed_data(runs, agent):
    state = runs[1]["state"]
    wms, key = state.world_model, jax.random.PRNGKey(3)
    losses = []
    for _ in range(30):
        key, k = jax.random.split(key)
        wms, m = agent.world_model_step(wms, state.tokenizer, state.replay, k)
        losses.append(float(m["loss"]))
    assert np.all(np.isfinite(losses))
    assert np.mean(losses[-5:]) < 0.8 * np.mean(losses[:5])


def test_token_cache_equals_encoding_on_the_fly(runs, agent):
    """The per-epoch token cache (DartConfig.token_cache) holds exactly the current tokenizer's tokens of the
    stored frames, and the cached world-model / actor-critic steps match the steps that re-encode (IRIS)."""
    state = runs[1]["state"]
    tok, rep = state.tokenizer, state.replay
    cache = agent.encode_replay(tok, rep)
    held = int(rb.size(rep))
    assert cache.shape == (agent.config.num_envs, agent.config.capacity, agent.config.world_model.tokens_per_frame)
    direct = np.asarray(agent.tokens(tok, rep.frames[:, :held]))
    np.testing.assert_array_equal(np.asarray(cache[:, :held]), direct)
    assert not np.all(direct == direct.reshape(-1)[0])  # real tokens, not a constant
    with pytest.raises(ValueError, match="aligned with the replay"):
        rb.sample_segments(rep, jax.random.PRNGKey(0), 2, 3, tokens=cache[:, :3])
    key = jax.random.PRNGKey(7)
    wm_a, ma = agent.world_model_step(state.world_model, tok, rep, key)
    wm_b, mb = agent.world_model_step_cached(state.world_model, cache, rep, key)
    assert float(ma["loss"]) == pytest.approx(float(mb["loss"]), rel=1e-5)
    for x, y in zip(jax.tree.leaves(wm_a.params), jax.tree.leaves(wm_b.params)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-6)
    pol_a, pa = agent.actor_critic_step(state.policy, state.world_model.params, tok, rep, key)
    pol_b, pb = agent.actor_critic_step_cached(state.policy, state.world_model.params, cache, rep, key)
    assert float(pa["loss"]) == pytest.approx(float(pb["loss"]), rel=1e-5, abs=1e-6)
    for x, y in zip(jax.tree.leaves(pol_a.params), jax.tree.leaves(pol_b.params)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-6)


def test_token_cache_chunks_cover_a_wrapped_replay(agent, runs):
    """Chunked encoding (encode_batch = 10: 5 slots per stream per call, a clamped last chunk, 2 streams) of a
    ring that has wrapped: every slot gets its frame's tokens; and the cost helpers count whole chunks. The ring
    has the runs' shape, so its chunks are the compiled program that fills the runs' token cache."""
    tok = runs[1]["state"].tokenizer
    n, cap = agent.config.num_envs, agent.config.capacity
    assert (n, cap) == (2, 128) and agent.encode_chunk_size() == 5 and cap % 5 == 3  # 25 chunks and a clamped one
    rep = rb.init(n, cap)
    rng = np.random.default_rng(0)
    for _ in range(3):  # 3 x 48 = 144 steps > 128: the ring wraps
        frames = rng.integers(0, 256, (48, n, 64, 64, 3), dtype=np.uint8)
        z = np.zeros((48, n), bool)
        rep = rb.add(rep, frames, np.zeros((48, n), np.int32), np.zeros((48, n), np.float32), z, z)
    assert int(rep.count) == 144 and agent.encode_chunk_size(13) == 5
    tokens = agent.encode_replay(tok, rep, jnp.full((n, cap, 16), -1, jnp.int32))
    np.testing.assert_array_equal(np.asarray(tokens), np.asarray(agent.tokens(tok, rep.frames)))
    assert agent.encode_cost(13) == 15 * 2 and agent.encode_cost(10) == 10 * 2


def test_train_epoch_with_and_without_the_cache_agree(runs, agent, monkeypatch):
    """The cache is filled after the tokenizer's steps: a whole epoch gives the same losses either way."""
    state = runs[1]["state"]
    out = {}
    for use in (False, True):
        monkeypatch.setattr(agent, "use_token_cache", lambda epoch, replay, use=use: use)
        out[use] = agent.train_epoch(state)
    (sa, ma), (sb, mb) = out[False], out[True]
    assert any(k.startswith("actor_critic/") for k in ma) and ma.keys() == mb.keys()
    for k in ma:
        assert ma[k] == pytest.approx(mb[k], rel=1e-4, abs=1e-5), k
    for x, y in zip(jax.tree.leaves(sa.policy.params), jax.tree.leaves(sb.policy.params)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-3, atol=1e-5)


def test_attention_map_and_cli_json(runs, agent, tmp_path, capsys):
    full_dir = runs[0]
    out = experiment.attention(full_dir, tmp_path / "att.png", states=20, agent=agent)
    k = agent.config.policy.tokens_per_obs
    m = np.asarray(out["map"])
    assert m.shape == (k + 2, k + 2) and out["states"] == 20
    np.testing.assert_allclose(m.sum(axis=1), 1.0, atol=1e-5)  # rows are attention distributions
    assert 0.0 <= out["mem_share"] <= 1.0 and out["mem_share"] == pytest.approx(m[0, -1])
    assert (tmp_path / "att.png").stat().st_size > 1000 and out["png"] == str(tmp_path / "att.png")
    # default PNG: inside the run directory, whether given the run dir or its checkpoints/
    assert experiment.default_attention_png(full_dir / "checkpoints") == full_dir / "attention.png"
    again = experiment.attention(full_dir, states=20, agent=agent)
    assert again["png"] == str(full_dir / "attention.png") and (full_dir / "attention.png").stat().st_size > 1000
    assert again["map"] == out["map"]


def test_run_dir_refusals(runs, cfg, agent, tmp_path):
    """A started run without resume, and resume with nothing to resume, are refused before any work."""
    with pytest.raises(RunDirError, match="already holds a started run"):
        experiment.train(cfg, runs[0], agent=agent, show_progress=False)
    with pytest.raises(RunDirError, match="nothing to resume"):
        experiment.train(cfg, tmp_path / "empty", resume=True, agent=agent, show_progress=False)


def test_bad_set_key_gives_a_clear_error(tmp_path, capsys):
    rc = cli.main(["train", "--preset", "cpu", "--run-dir", str(tmp_path), "--set", "policy.memmory=masked"], PRESETS)
    err = capsys.readouterr().err
    assert rc == 2 and "policy.memmory" in err and "memory" in err
    rc = cli.main(["train", "--preset", "cpu", "--run-dir", str(tmp_path), "policy.memory=off"], PRESETS)
    err = capsys.readouterr().err
    assert rc == 2 and "masked" in err
    # --help-config needs no --run-dir and shows the overrides, given either way
    rc = cli.main(["train", "--game", "Breakout", "--help-config", "policy.memory=masked", "--set", "epochs=3"],
                  PRESETS)
    out = capsys.readouterr().out
    assert rc == 0 and "'Breakout'" in out and "'masked'" in out
    rc = cli.main(["train", "--preset", "cpu"], PRESETS)
    assert rc == 2 and "--run-dir is required" in capsys.readouterr().err
    assert cli.main(["presets"], PRESETS) == 0 and "paper" in capsys.readouterr().out
    assert set(cli.VERBS) == {"train", "attention", "random-baseline", "presets"}
    # the Table 3.2 ablations are reachable from --set
    c = _config("Breakout", ["policy.positional_encoding=false", "policy.epsilon=0", "policy.memory=masked",
                             "policy.obs_mask_ratio=0.5"])
    assert c.game == "Breakout" and not c.policy.positional_encoding and c.policy.memory == "masked"
    with pytest.raises(ConfigError):
        _config(None, ["epochs=-1"])


def test_crafter_collects_and_scores():
    """DART on Crafter: the host-batched Crafter env inside the compiled collection and evaluation scans,
    17 actions, and the Crafter score of what the test episodes unlocked."""
    cfg = _config("Crafter", TEST_SETTINGS + [
        "crafter_area=16", "crafter_length=30", "collect_steps=40", "eval_chunk=16"])
    agent = DartAgent(cfg)
    assert agent.num_actions == 17 and agent.config.policy.num_actions == 17
    state = agent.init(jax.random.PRNGKey(0))
    state, m = agent.collect_epoch(state)
    assert int(state.env_steps) == 80 and int(state.replay.count) == 40
    assert m["collect/episodes"] >= 2.0  # 30-step episodes: every world finished at least one
    frames = np.asarray(state.replay.frames[:, :40])
    assert frames.shape == (2, 40, 64, 64, 3) and frames.std() > 0.0  # real rendered Crafter frames
    scores = agent.evaluate(state, jax.random.PRNGKey(1))
    ach = agent.last_eval_achievements
    assert scores.shape == (2,) and ach.shape == (2, 22) and set(np.unique(ach)) <= {0.0, 1.0}
    cm = agent.crafter_metrics()
    rates = np.array(list(cm["success_rates"].values()))
    np.testing.assert_allclose(rates, 100.0 * ach.mean(axis=0))
    expected = np.expm1(np.mean(np.log1p(rates)))  # Hafner 2021, Eq. 1
    assert cm["crafter_score"] == pytest.approx(expected, rel=1e-5, abs=1e-6)
