"""Tests of the chapter-2 priors (jaxprior.reward.models) and their KL rewards (jaxprior.reward.kl_reward).

One small prior is trained once per module on two synthetic operator processes (7 experts, 8 novices);
the learning, reward and separation tests share it.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxprior.core import config as cfglib
from jaxprior.reward import dataset
from synthetic_operators import write_synthetic_dataset
from jaxprior.reward import kl_reward
from jaxprior.reward import models
from jaxprior.reward import stats

EPOCHS = 30
dynamic_reward = jax.jit(kl_reward.dynamic_reward)
safety_reward = jax.jit(kl_reward.safety_reward)


def _windows(ds, ids, stride):
    pairs = [models.make_windows(ds[i], 32, stride=stride) for i in ids]
    return np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    ds = write_synthetic_dataset(tmp_path_factory.mktemp("synthetic"), n_expert=7, n_novice=8, steps=(150, 300), seed=1)
    split = dataset.split_experts(ds, 5, seed=0)
    # lr 3e-3, batch 32 and every 2nd window (thesis: 1e-4, 8, all) so that a few epochs suffice on CPU
    prior, hist = kl_reward.fit_expert_prior(ds, split, key=jax.random.PRNGKey(0), epochs=EPOCHS, batch_size=32, lr=3e-3, stride=2)
    train_w = _windows(ds, split.train, stride=2)
    train_s = np.concatenate([models.safety_inputs(ds[i]) for i in split.train])
    return dict(ds=ds, split=split, prior=prior, dyn_hist=hist["dynamics"], inf_hist=hist["infraction"],
                train_w=train_w, train_s=train_s)


# ----------------------------------------------------------------------------------------------------
# Data preparation
# ----------------------------------------------------------------------------------------------------


def test_windows_are_inputs_and_targets_shifted_by_one():
    x = np.arange(50 * 3, dtype=np.float64).reshape(50, 3)
    inputs, targets = models.make_windows(x, 32)
    assert inputs.shape == targets.shape == (50 - 32, 32, 3)
    for t in (0, 7, 17):
        np.testing.assert_array_equal(inputs[t], x[t : t + 32])  # I_t = X_t .. X_{t+31}
        np.testing.assert_array_equal(targets[t], x[t + 1 : t + 33])  # O_t = X_{t+1} .. X_{t+32}
    np.testing.assert_array_equal(inputs[:, 1:], targets[:, :-1])
    strided, _ = models.make_windows(x, 32, stride=5)
    assert strided.shape == (4, 32, 3)
    np.testing.assert_array_equal(strided[3], x[15:47])
    with pytest.raises(ValueError, match="fewer than one window"):
        models.make_windows(x[:32], 32)


def test_safety_input_modes():
    inc = np.zeros((10, 5))
    inc[1, 0] = 1
    inc[2, 3] = 2
    inc[8, 0] = 1
    w = models.safety_inputs(inc, "window", window=3)
    expected_sum = [0, 1, 3, 3, 2, 0, 0, 0, 1, 1]  # counts in steps t-2..t
    np.testing.assert_array_equal(w.sum(1), expected_sum)
    np.testing.assert_array_equal(w[3], [1, 0, 0, 2, 0])
    np.testing.assert_array_equal(models.safety_inputs(inc, "cumulative")[-1], [2, 0, 0, 2, 0])
    np.testing.assert_array_equal(models.safety_inputs(inc, "increment"), inc)
    np.testing.assert_allclose(np.asarray(models.total_infractions(w)), expected_sum)


def test_teacher_forced_decoder_is_causal_and_uses_z(trained):
    cfg = trained["prior"].dyn_config
    model = models.DynamicsVAE(cfg)
    key = jax.random.PRNGKey(0)
    x = jax.random.normal(key, (2, 32, 3))
    params = trained["prior"].dynamics["net"]
    z = jax.random.normal(jax.random.PRNGKey(1), (2, cfg.latent_dim))
    dec = jax.jit(lambda z, inp: model.apply({"params": params}, z, inp, method=models.DynamicsVAE.decode))
    base = dec(z, x)
    changed = dec(z, x.at[:, 20].add(5.0))
    np.testing.assert_allclose(changed[:, :20], base[:, :20], atol=1e-6)  # steps before 20 unaffected
    assert float(jnp.abs(changed[:, 20:] - base[:, 20:]).max()) > 1e-3
    assert float(jnp.abs(dec(z + 1.0, x) - base).max()) > 1e-3  # z initialises the decoder state
    # dropout of teacher-forced inputs only in training
    forward = jax.jit(lambda x, k, train: model.apply({"params": params}, x, k, train)[0], static_argnums=2)
    out_eval = forward(x, key, False)
    np.testing.assert_array_equal(out_eval, forward(x, key, False))
    assert float(jnp.abs(forward(x, key, True) - out_eval).max()) > 1e-4


def test_config_fields_are_documented():
    for cls in (models.DynamicsVAEConfig, models.InfractionVAEConfig, kl_reward.RewardConfig):
        assert cfglib.fields_without_doc(cls) == []
    with pytest.raises(cfglib.ConfigError):
        models.InfractionVAEConfig(mode="sometimes")


# ----------------------------------------------------------------------------------------------------
# Learning
# ----------------------------------------------------------------------------------------------------


def test_dynamics_vae_loss_falls(trained):
    h = trained["dyn_hist"]
    assert h["train_loss"].shape == h["heldout_loss"].shape == (EPOCHS,)
    assert h["train_loss"][-1] < 0.2 * h["train_loss"][0]
    assert h["heldout_loss"][-1] < 0.5 * h["heldout_loss"][0]
    np.testing.assert_allclose(h["train_loss"], h["train_recon"] + 1.0 * h["train_kl"], rtol=1e-5)
    assert h["train_kl"][-1] > 0.05  # the posterior did not collapse (decoder input dropout)


def test_infraction_vae_loss_falls_and_predicts_counts(trained):
    h = trained["inf_hist"]
    assert h["train_loss"].shape == h["heldout_loss"].shape == (EPOCHS,)
    assert h["train_loss"][-1] < 0.3 * h["train_loss"][0]
    np.testing.assert_allclose(h["train_loss"], h["train_recon"] + 0.1 * h["train_kl"], rtol=1e-5)
    prior = trained["prior"]
    counts = np.zeros((5, 5), np.float32)
    counts[1, 0] = 1
    counts[2, 4] = 1
    counts[3, [0, 3]] = 1
    counts[4, [1, 2, 4]] = 1
    s_hat = np.asarray(models.predict_infractions(prior.infraction, prior.inf_config, counts))
    np.testing.assert_allclose(s_hat, [0, 1, 1, 2, 3], atol=0.5)  # Ŝ_t estimates S_t = Σ K_t
    assert np.all(np.diff(s_hat[[0, 1, 3, 4]]) > 0)


def test_training_rejects_too_little_data():
    x = np.zeros((5, 32, 3), np.float32)
    with pytest.raises(ValueError, match="batch of 8"):
        models.train_dynamics_vae((x, x), key=jax.random.PRNGKey(0), epochs=1)
    with pytest.raises(ValueError, match=r"\(N, 32, 3\)"):
        models.train_dynamics_vae((x[:, :10], x[:, :10]), key=jax.random.PRNGKey(0), epochs=1)


# ----------------------------------------------------------------------------------------------------
# KL algebra
# ----------------------------------------------------------------------------------------------------


def test_gaussian_kl_matches_monte_carlo():
    rng = np.random.default_rng(0)
    mu_p, mu_q = rng.normal(size=3), rng.normal(size=3)
    lv_p, lv_q = rng.normal(scale=0.5, size=3), rng.normal(scale=0.5, size=3)
    closed = float(kl_reward.gaussian_kl(mu_p, lv_p, mu_q, lv_q))
    z = mu_p + np.exp(0.5 * lv_p) * rng.normal(size=(400_000, 3))

    def log_density(z, mu, lv):
        return -0.5 * np.sum(lv + np.log(2 * np.pi) + (z - mu) ** 2 / np.exp(lv), axis=-1)

    mc = np.mean(log_density(z, mu_p, lv_p) - log_density(z, mu_q, lv_q))
    assert closed > 0
    assert abs(mc - closed) < 0.02 * closed + 0.01
    assert float(kl_reward.gaussian_kl(mu_p, lv_p, mu_p, lv_p)) == pytest.approx(0.0, abs=1e-6)
    # the VAE regulariser is the same formula with q = N(0, I) as second argument
    np.testing.assert_allclose(
        float(models.gaussian_kl_to_standard(jnp.asarray(mu_p), jnp.asarray(lv_p))),
        float(kl_reward.gaussian_kl(mu_p, lv_p, np.zeros(3), np.zeros(3))), rtol=1e-5,
    )


def test_moment_match_equals_mixture_moments():
    rng = np.random.default_rng(1)
    mu = rng.normal(size=(4, 2)) * 2
    lv = rng.normal(size=(4, 2)) * 0.3
    m, lv_m = kl_reward.moment_match(mu, lv)
    comp = rng.integers(0, 4, 300_000)
    samples = mu[comp] + np.exp(0.5 * lv[comp]) * rng.normal(size=(300_000, 2))
    np.testing.assert_allclose(m, samples.mean(0), atol=0.03)
    np.testing.assert_allclose(np.exp(lv_m), samples.var(0), rtol=0.02)


# ----------------------------------------------------------------------------------------------------
# Rewards
# ----------------------------------------------------------------------------------------------------


def test_rewards_are_bounded_even_for_extreme_inputs(trained):
    prior = trained["prior"]
    rng = np.random.default_rng(2)
    windows = np.concatenate([
        rng.uniform(0, 100, (16, 32, 3)), np.full((2, 32, 3), 1e4), np.full((2, 32, 3), -1e4),
    ]).astype(np.float32)
    safety = np.concatenate([rng.integers(0, 20, (16, 5)), np.full((2, 5), 1e4)]).astype(np.float32)
    for r in (dynamic_reward(prior, windows), safety_reward(prior, safety)):
        r = np.asarray(r)
        assert np.all(np.isfinite(r)) and r.min() >= -1.0 and r.max() <= 1.0
    assert float(safety_reward(prior, np.full((1, 5), 1e4, np.float32))[0]) == -1.0
    # kappa is the 95th percentile of the training experts' KLs: 95 % of expert inputs earn R >= 0
    r_train = np.asarray(dynamic_reward(prior, trained["train_w"][0]))
    assert np.mean(r_train >= -1e-6) == pytest.approx(0.95, abs=0.01)


def test_rewards_prefer_expert_like_inputs(trained):
    ds, split, prior = trained["ds"], trained["split"], trained["prior"]
    held, _ = _windows(ds, split.heldout, stride=4)
    novice, _ = _windows(ds, split.novices, stride=4)
    r_held = np.asarray(dynamic_reward(prior, held))
    r_novice = np.asarray(dynamic_reward(prior, novice))
    assert r_held.mean() > r_novice.mean() + 0.5
    auc = stats.roc_auc(np.concatenate([r_held, r_novice]), np.r_[np.ones(len(r_held)), np.zeros(len(r_novice))])
    assert auc > 0.7
    counts = np.zeros((4, 5), np.float32)
    counts[1, 4] = 1
    counts[2, 4] = 3
    counts[3] = 2
    r_s = np.asarray(safety_reward(prior, counts))
    assert r_s[0] > 0.5  # no recent infraction: as the typical expert step
    assert r_s[0] > r_s[1] > r_s[2] - 1e-6 and r_s[1] >= r_s[3] - 1e-6


def test_separation_mechanism_on_synthetic_operators(trained):
    """The scoring mechanism on *synthetic* operators whose feature levels are set from Table 2.6 (expert vs
    task columns) - not a claim about the simulated excavator population. The real pipeline's separation
    (200 MJX operators, held-out experts) is measured by `jaxprior reward fit-priors` / the `medium` preset
    and committed in docs/results/ch2_medium_separation.json; it is too slow for a test."""
    ds, split, prior = trained["ds"], trained["split"], trained["prior"]
    res = kl_reward.evaluate_separation(prior, ds, split.evaluation, bootstrap=200)
    assert res["n_expert"] == 2 and res["n_novice"] == 8
    assert res["aggregate"] == "total" and set(res["by_aggregate"]) == {"total", "mean"}
    assert set(res["predicted"]) == set(split.evaluation)
    assert res["roc_auc"] >= 0.9 and res["roc_auc_dynamic"] >= 0.75
    assert res["mean_expert"] > res["mean_novice"]
    assert res["spearman"] > 0.3
    for key in ("roc_auc", "roc_auc_dynamic", "roc_auc_safety", "spearman"):
        lo, hi = res[f"{key}_ci"]
        assert lo <= res[key] <= hi, key
    sid = split.heldout[0]
    assert kl_reward.predict_score(prior, ds[sid]) == pytest.approx(res["predicted"][sid]["combined"], abs=1e-6)
    mean = kl_reward.predict_score(prior, ds[sid], aggregate="mean")
    assert res["by_aggregate"]["mean"]["mean_expert"] != res["mean_expert"] and -1.0 <= mean <= 1.0


def test_literal_reward_form_is_one_minus_kl():
    kl = jnp.asarray([0.0, 0.5, 7.0])
    assert np.allclose(kl_reward.kl_to_reward(kl, jnp.asarray(0.25), 2.0, "literal"), [1.0, 0.5, -6.0])  # Eq. 2.8, unbounded
    assert np.allclose(kl_reward.kl_to_reward(kl, jnp.asarray(0.25), 2.0), [1.0, -1.0, -1.0])  # bounded: 1 - min(KL/κ, c)


def test_session_score_aggregates():
    r = {"dynamic": np.array([1.0, 0.5, -1.0]), "safety": np.array([1.0, 1.0, 0.0, 0.0])}
    total = kl_reward.session_score(r, "total")
    assert total == {"dynamic": pytest.approx(-2.5), "safety": pytest.approx(-2.0), "combined": pytest.approx(-2.25)}
    mean = kl_reward.session_score(r, "mean")
    assert mean["dynamic"] == pytest.approx(1 / 6) and mean["safety"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="aggregate"):
        kl_reward.session_score(r, "median")


def test_bootstrap_ci_is_seeded_and_brackets_the_statistic():
    x = np.random.default_rng(0).normal(size=200)
    lo, hi = stats.bootstrap_ci(np.mean, x, n=300, seed=1)
    assert lo < x.mean() < hi and hi - lo < 0.4  # ~ 2 x 1.96 / sqrt(200) = 0.28
    assert stats.bootstrap_ci(np.mean, x, n=300, seed=1) == [lo, hi]
    # stratified: a perfectly separating score keeps AUC 1 in every resample
    auc = lambda p, q: stats.roc_auc(np.r_[p, q], np.r_[np.ones(len(p)), np.zeros(len(q))])  # noqa: E731
    assert stats.bootstrap_ci(auc, np.arange(5) + 10.0, np.arange(7.0), n=50) == [1.0, 1.0]


def test_roc_auc_known_cases():
    assert stats.roc_auc([0.1, 0.2, 0.8, 0.9], [0, 0, 1, 1]) == 1.0
    assert stats.roc_auc([0.1, 0.2, 0.8, 0.9], [1, 1, 0, 0]) == 0.0
    assert stats.roc_auc([0.5, 0.5, 0.5, 0.5], [0, 1, 0, 1]) == 0.5
    assert stats.roc_auc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == 0.75  # 3 of 4 pairs ordered
    assert stats.roc_auc([1.0, 1.0, 2.0], [1, 0, 1]) == 0.75  # one tied pair counts 1/2
    with pytest.raises(ValueError, match="positives and negatives"):
        stats.roc_auc([0.1, 0.2], [1, 1])
    assert stats.spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert stats.spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)


def test_rewards_jit_and_online_windows_match_offline(trained):
    ds, split, prior = trained["ds"], trained["split"], trained["prior"]
    session = ds[split.heldout[0]]
    x = session.features().astype(np.float32)
    inc = session.counter_increments(prior.inf_config.inputs).astype(np.float32)
    padded = np.broadcast_to(x[0], (1, 32, 3))  # first step online: window padded with the first value
    windows = np.concatenate([padded, models.sliding_windows(x, 32)])
    safety = models.safety_inputs(session, prior.inf_config.mode, prior.inf_config.window)
    r_d = np.asarray(dynamic_reward(prior, windows))  # jitted
    np.testing.assert_allclose(r_d[:4], np.asarray(kl_reward.dynamic_reward(prior, windows[:4])), atol=1e-5)  # eager
    r_s = np.asarray(safety_reward(prior, safety))
    np.testing.assert_allclose(r_s, np.asarray(kl_reward.safety_reward(prior, safety)), atol=1e-5)

    # the PPO hook's carry, stepped through the session inside one jitted scan (2 identical worlds)
    def scan_fn(carry, xs):
        feat, incr = xs
        carry, rd, rs, _ = kl_reward.reward_step(prior, carry, jnp.stack([feat, feat]), jnp.stack([incr, incr]), jnp.zeros(2, bool))
        return carry, (rd[0], rs[0])

    run = jax.jit(lambda c, xs: jax.lax.scan(scan_fn, c, xs))
    carry, (online_d, online_s) = run(kl_reward.init_reward_windows(prior, 2), (jnp.asarray(x), jnp.asarray(inc)))
    np.testing.assert_allclose(np.asarray(online_d)[31:], r_d[1:], atol=1e-4)  # full windows = offline windows
    np.testing.assert_allclose(float(online_d[0]), r_d[0], atol=1e-4)
    np.testing.assert_allclose(np.asarray(online_s), r_s, atol=1e-4)
    assert int(carry.steps[0]) == session.steps
    np.testing.assert_allclose(np.asarray(carry.dynamics[0]), x[-32:])
    # done resets a world: its next step starts a fresh episode
    carry, _, _, _ = kl_reward.reward_step(prior, carry, jnp.asarray(x[:2]), jnp.asarray(inc[:2]), jnp.array([True, False]))
    assert carry.steps.tolist() == [0, session.steps + 1]
    carry, _, _, _ = kl_reward.reward_step(prior, carry, jnp.full((2, 3), 7.0), jnp.ones((2, 5)), jnp.zeros(2, bool))
    np.testing.assert_allclose(np.asarray(carry.dynamics[0]), 7.0)
    np.testing.assert_allclose(np.asarray(carry.increments[0]).sum(0), 1.0)
    # env info -> reward inputs
    info = {name: jnp.arange(2.0) for name in (*prior.dyn_config.features, *prior.inf_config.inputs)}
    assert kl_reward.features_from_info(prior, info).shape == (2, 3) and kl_reward.increments_from_info(prior, info).shape == (2, 5)
    with pytest.raises(KeyError, match="poles_fell"):
        kl_reward.increments_from_info(prior, {k: v for k, v in info.items() if k != "poles_fell"})


# ----------------------------------------------------------------------------------------------------
# Saving and loading
# ----------------------------------------------------------------------------------------------------


def test_prior_save_load_round_trip(trained, tmp_path):
    prior = trained["prior"]
    path = kl_reward.save_prior(tmp_path / "prior.npz", prior)
    loaded = kl_reward.load_prior(path)
    assert loaded.dyn_config == prior.dyn_config and loaded.inf_config == prior.inf_config
    assert loaded.reward_config == prior.reward_config
    a, b = jax.tree_util.tree_flatten_with_path(prior)[0], jax.tree_util.tree_flatten_with_path(loaded)[0]
    assert [p for p, _ in a] == [p for p, _ in b]
    for (_, x), (_, y) in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    w = trained["train_w"][0][:16]
    np.testing.assert_array_equal(np.asarray(dynamic_reward(loaded, w)), np.asarray(dynamic_reward(prior, w)))


def test_missing_or_corrupt_prior_file_names_the_path(trained, tmp_path):
    missing = tmp_path / "nope.npz"
    with pytest.raises(models.PriorFileError, match=str(missing)):
        kl_reward.load_prior(missing)
    path = kl_reward.save_prior(tmp_path / "prior.npz", trained["prior"])
    data = bytearray(path.read_bytes())
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(models.PriorFileError, match=str(truncated)):
        kl_reward.load_prior(truncated)
    flipped = tmp_path / "flipped.npz"
    data[len(data) // 3] ^= 0xFF
    flipped.write_bytes(bytes(data))
    with pytest.raises(models.PriorFileError, match=str(flipped)):
        kl_reward.load_prior(flipped)
    other = models.save_params(tmp_path / "other.npz", {"w": np.ones(3)}, {"kind": "something"})
    with pytest.raises(models.PriorFileError, match="not an ExpertPrior"):
        kl_reward.load_prior(other)
    # a prior whose params disagree with its stored config is refused
    bad = dataclasses.replace(trained["prior"], dyn_config=models.DynamicsVAEConfig(decoder_hidden=16))
    mismatched = kl_reward.save_prior(tmp_path / "mismatch.npz", bad)
    with pytest.raises(models.PriorFileError, match=str(mismatched)):
        kl_reward.load_prior(mismatched)
