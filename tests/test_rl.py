"""Tests for jaxprior.core.rl: every number is checked against a plain-python/numpy/scipy reference."""

import math
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.special
import scipy.stats

from jaxprior.core import rl

# ------------------------------------------------------------------------------------------------
# references and fixtures
# ------------------------------------------------------------------------------------------------


def gae_reference(r, v, nv, term, done, gamma, lam):
    """Plain python loop, float64, written straight from Schulman et al. 2016 with the term/done split."""
    T, B = r.shape
    adv = np.zeros((T, B))
    for b in range(B):
        nxt = 0.0
        for t in reversed(range(T)):
            delta = r[t, b] + gamma * (1.0 - term[t, b]) * nv[t, b] - v[t, b]
            nxt = delta + gamma * lam * (1.0 - done[t, b]) * nxt
            adv[t, b] = nxt
    return adv, adv + v


def lambda_reference(r, nv, term, done, gamma, lam):
    T, B = r.shape
    out = np.zeros((T, B))
    for b in range(B):
        for t in reversed(range(T)):
            boot = nv[t, b] if (done[t, b] or t == T - 1) else out[t + 1, b]
            out[t, b] = r[t, b] + gamma * (1.0 - term[t, b]) * ((1.0 - lam) * nv[t, b] + lam * boot)
    return out


def random_rollout(seed, T=23, B=6):
    rng = np.random.default_rng(seed)
    r = rng.normal(size=(T, B))
    v = rng.normal(size=(T, B))
    nv = rng.normal(size=(T, B))
    term = rng.random((T, B)) < 0.12
    trunc = (rng.random((T, B)) < 0.12) & ~term
    done = term | trunc
    assert term.any() and trunc.any()  # the data really mixes both kinds of episode end
    return r, v, nv, term, done


def f32(*xs):
    return [jnp.asarray(x, jnp.float32) for x in xs]


# ------------------------------------------------------------------------------------------------
# GAE and lambda-returns
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_gae_matches_python_loop(seed):
    r, v, nv, term, done = random_rollout(seed)
    ref_adv, ref_ret = gae_reference(r, v, nv, term.astype(float), done.astype(float), 0.97, 0.9)
    # flags as bool on purpose (the losses accept bool masks) and as float
    adv, ret = rl.gae(*f32(r, v, nv), jnp.asarray(term), jnp.asarray(done), gamma=0.97, lam=0.9)
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-5, atol=1e-5)
    adv2, _ = rl.gae(*f32(r, v, nv, term, done), gamma=0.97, lam=0.9)
    np.testing.assert_allclose(adv2, ref_adv, rtol=1e-5, atol=1e-5)


def test_gae_truncation_bootstraps_termination_does_not():
    r = np.ones((3, 1))
    v = np.full((3, 1), 0.5)
    nv = np.array([[2.0], [3.0], [4.0]])
    gamma, lam = 0.9, 0.8
    # episode truncated at t=1: δ1 = 1 + 0.9*3 - 0.5 = 3.2 (bootstraps), recursion cut after t=1
    # δ0 = 1 + 0.9*2 - 0.5 = 2.3, δ2 = 1 + 0.9*4 - 0.5 = 4.1
    trunc_term = np.zeros((3, 1))
    trunc_done = np.array([[0.0], [1.0], [0.0]])
    adv, ret = rl.gae(*f32(r, v, nv, trunc_term, trunc_done), gamma=gamma, lam=lam)
    np.testing.assert_allclose(adv[:, 0], [2.3 + 0.72 * 3.2, 3.2, 4.1], rtol=1e-6)
    np.testing.assert_allclose(ret[:, 0], [2.3 + 0.72 * 3.2 + 0.5, 3.7, 4.6], rtol=1e-6)
    # terminated at t=1: δ1 = 1 - 0.5 = 0.5 (no bootstrap from next_values[1] = 3)
    term = trunc_done.copy()
    adv_t, _ = rl.gae(*f32(r, v, nv, term, trunc_done), gamma=gamma, lam=lam)
    np.testing.assert_allclose(adv_t[:, 0], [2.3 + 0.72 * 0.5, 0.5, 4.1], rtol=1e-6)


@pytest.mark.parametrize("seed", [2, 3])
def test_lambda_returns_matches_python_loop(seed):
    r, _, nv, term, done = random_rollout(seed)
    ref = lambda_reference(r, nv, term.astype(float), done.astype(float), 0.995, 0.95)
    out = rl.lambda_returns(*f32(r, nv), jnp.asarray(term), jnp.asarray(done), gamma=0.995, lam=0.95)
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-5)


def test_lambda_returns_equal_gae_returns_when_values_consistent():
    r, v, nv, term, done = random_rollout(4)
    # consistency: V(s'_t) == V(s_{t+1}) whenever the episode continues
    nv = nv.copy()
    cont = ~done[:-1]
    nv[:-1][cont] = v[1:][cont]
    _, ret = rl.gae(*f32(r, v, nv, term, done), gamma=0.99, lam=0.7)
    lr = rl.lambda_returns(*f32(r, nv, term, done), gamma=0.99, lam=0.7)
    np.testing.assert_allclose(lr, ret, rtol=1e-5, atol=1e-5)
    # and the equality really depends on the consistency: break it and they differ
    v_bad = v + 1.0
    _, ret_bad = rl.gae(*f32(r, v_bad, nv, term, done), gamma=0.99, lam=0.7)
    assert np.max(np.abs(np.asarray(ret_bad) - np.asarray(lr))) > 0.1


def mc_reference(r, nv, term, done, gamma):
    """Discounted reward sum to the episode end; bootstrap γ^k V(s') at truncations / the horizon."""
    T, B = r.shape
    out = np.zeros((T, B))
    for b in range(B):
        for t in range(T):
            g, disc = 0.0, 1.0
            for k in range(t, T):
                g += disc * r[k, b]
                disc *= gamma
                if term[k, b]:
                    break
                if done[k, b] or k == T - 1:
                    g += disc * nv[k, b]
                    break
            out[t, b] = g
    return out


def test_lambda_one_is_monte_carlo_and_lambda_zero_is_td():
    r, v, nv, term, done = random_rollout(5, T=15, B=4)
    gamma = 0.9
    mc = mc_reference(r, nv, term, done, gamma)
    td = r + gamma * (1.0 - term) * nv
    args = f32(r, nv, term, done)
    np.testing.assert_allclose(rl.lambda_returns(*args, gamma=gamma, lam=1.0), mc, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(rl.lambda_returns(*args, gamma=gamma, lam=0.0), td, rtol=1e-5, atol=1e-5)
    _, ret0 = rl.gae(*f32(r, v, nv, term, done), gamma=gamma, lam=0.0)
    np.testing.assert_allclose(ret0, td, rtol=1e-5, atol=1e-5)
    # GAE(λ=1) telescopes to the Monte-Carlo return when V(s'_t) == V(s_{t+1}) inside an episode
    nv_c = nv.copy()
    cont = ~done[:-1]
    nv_c[:-1][cont] = v[1:][cont]
    _, ret1 = rl.gae(*f32(r, v, nv_c, term, done), gamma=gamma, lam=1.0)
    np.testing.assert_allclose(ret1, mc_reference(r, nv_c, term, done, gamma), rtol=1e-5, atol=1e-5)


def test_gae_and_lambda_returns_jit_and_trailing_dims():
    r, v, nv, term, done = random_rollout(6, T=8, B=6)
    r3, v3, nv3, t3, d3 = (x.reshape(8, 2, 3) for x in (r, v, nv, term, done))
    f = jax.jit(lambda *a: rl.gae(*a, gamma=0.9, lam=0.95))
    adv, _ = f(*f32(r3, v3, nv3, t3, d3))
    ref, _ = gae_reference(r, v, nv, term.astype(float), done.astype(float), 0.9, 0.95)
    np.testing.assert_allclose(np.asarray(adv).reshape(8, 6), ref, rtol=1e-5, atol=1e-5)
    g = jax.jit(lambda *a: rl.lambda_returns(*a, gamma=0.9, lam=0.95))
    lr = g(*f32(r3, nv3, t3, d3))
    np.testing.assert_allclose(
        np.asarray(lr).reshape(8, 6), lambda_reference(r, nv, term, done, 0.9, 0.95), rtol=1e-5, atol=1e-5
    )


def test_gae_shape_errors():
    x = jnp.zeros((5, 3))
    with pytest.raises(ValueError, match=r"next_values must have the shape of rewards \(5, 3\), got shape \(5, 4\)"):
        rl.gae(x, x, jnp.zeros((5, 4)), x, x, gamma=0.9, lam=0.9)
    with pytest.raises(ValueError, match="dones"):
        rl.lambda_returns(x, x, x, jnp.zeros((4, 3)), gamma=0.9, lam=0.9)


# ------------------------------------------------------------------------------------------------
# PPO losses
# ------------------------------------------------------------------------------------------------

RATIOS = np.array([0.5, 1.0, 1.5, 0.5, 1.5])
ADVS = np.array([1.0, -1.0, 1.0, -1.0, -1.0])
# per-sample min(rA, clip(r)A) with ε = 0.2:
#  0.5 (unclipped), -1 (r=1), 1.2 (clipped), -0.8 (clipped), -1.5 (unclipped)
SURR = np.array([0.5, -1.0, 1.2, -0.8, -1.5])


def test_ppo_policy_loss_hand_numbers():
    old = np.array([-1.0, -0.3, -2.0, -0.7, -1.2])
    new = old + np.log(RATIOS)
    loss, info = rl.ppo_policy_loss(*f32(new, old, ADVS), clip_eps=0.2)
    np.testing.assert_allclose(loss, -SURR.mean(), rtol=1e-6)  # = 0.32
    np.testing.assert_allclose(info["clip_fraction"], 0.8, rtol=1e-6)
    kl = np.mean((RATIOS - 1) - np.log(RATIOS))
    np.testing.assert_allclose(info["approx_kl"], kl, rtol=1e-5)
    np.testing.assert_allclose(info["ratio_mean"], 1.0, rtol=1e-6)

    # gradient flows only through the unclipped samples: d loss / d logp_i = -r_i A_i / N
    grad = jax.grad(lambda lp: rl.ppo_policy_loss(lp, *f32(old, ADVS), clip_eps=0.2)[0])(f32(new)[0])
    np.testing.assert_allclose(grad, [-0.1, 0.2, 0.0, 0.0, 0.3], rtol=1e-5, atol=1e-7)

    mask = np.array([1.0, 1.0, 1.0, 0.0, 0.0])
    loss_m, info_m = rl.ppo_policy_loss(*f32(new, old, ADVS), clip_eps=0.2, mask=jnp.asarray(mask))
    np.testing.assert_allclose(loss_m, -SURR[:3].mean(), rtol=1e-6)
    np.testing.assert_allclose(info_m["clip_fraction"], 2.0 / 3.0, rtol=1e-6)
    np.testing.assert_allclose(info_m["ratio_mean"], 1.0, rtol=1e-6)
    np.testing.assert_allclose(info_m["approx_kl"], np.mean(((RATIOS - 1) - np.log(RATIOS))[:3]), rtol=1e-5)

    jitted = jax.jit(lambda a, b, c: rl.ppo_policy_loss(a, b, c, clip_eps=0.2))
    np.testing.assert_allclose(jitted(*f32(new, old, ADVS))[0], -SURR.mean(), rtol=1e-6)
    with pytest.raises(ValueError, match="advantages must have the shape of log_prob"):
        rl.ppo_policy_loss(jnp.zeros(5), jnp.zeros(5), jnp.zeros(4), clip_eps=0.2)


def test_ppo_value_loss_plain_clipped_and_masked():
    v = np.array([1.0, 2.0, 3.0, 1.4])
    old = np.array([1.5, 1.5, 1.5, 1.0])
    ret = np.array([0.0, 2.0, 5.0, 1.3])
    sq = (v - ret) ** 2  # [1, 0, 4, 0.01]
    np.testing.assert_allclose(rl.ppo_value_loss(*f32(v, old, ret)), 0.5 * sq.mean(), rtol=1e-6)
    np.testing.assert_allclose(rl.ppo_value_loss(f32(v)[0], None, f32(ret)[0]), 0.5 * sq.mean(), rtol=1e-6)
    # v_clip = old + clip(v - old, ±0.2) = [1.3, 1.7, 1.7, 1.2]; (v_clip-R)^2 = [1.69, 0.09, 10.89, 0.01]
    clipped = np.maximum(sq, np.array([1.69, 0.09, 10.89, 0.01]))
    np.testing.assert_allclose(rl.ppo_value_loss(*f32(v, old, ret), clip_eps=0.2), 0.5 * clipped.mean(), rtol=1e-5)
    mask = jnp.asarray([1.0, 0.0, 1.0, 0.0])
    np.testing.assert_allclose(
        rl.ppo_value_loss(*f32(v, old, ret), clip_eps=0.2, mask=mask), 0.5 * (1.69 + 10.89) / 2, rtol=1e-5
    )
    with pytest.raises(ValueError, match="old_values is required"):
        rl.ppo_value_loss(f32(v)[0], None, f32(ret)[0], clip_eps=0.2)


def test_normalize_advantages_and_explained_variance():
    rng = np.random.default_rng(7)
    a = rng.normal(3.0, 2.5, size=(6, 5))
    out = np.asarray(rl.normalize_advantages(jnp.asarray(a, jnp.float32)))
    np.testing.assert_allclose(out, (a - a.mean()) / (a.std() + 1e-8), rtol=1e-4, atol=1e-5)
    mask = rng.random((6, 5)) < 0.6
    out_m = np.asarray(rl.normalize_advantages(jnp.asarray(a, jnp.float32), jnp.asarray(mask)))
    va = a[mask]
    np.testing.assert_allclose(out_m[mask], (va - va.mean()) / (va.std() + 1e-8), rtol=1e-4, atol=1e-5)
    assert np.all(out_m[~mask] == 0.0)

    target = rng.normal(size=(40,))
    pred = target + 0.3 * rng.normal(size=(40,))
    ev = rl.explained_variance(*f32(pred, target))
    np.testing.assert_allclose(ev, 1 - np.var(target - pred) / np.var(target), rtol=1e-5)
    np.testing.assert_allclose(rl.explained_variance(*f32(target, target)), 1.0, rtol=1e-6)
    np.testing.assert_allclose(
        rl.explained_variance(jnp.full((40,), target.mean(), jnp.float32), f32(target)[0]), 0.0, atol=1e-5
    )
    assert np.isnan(rl.explained_variance(jnp.zeros(4), jnp.ones(4)))


# ------------------------------------------------------------------------------------------------
# distributions
# ------------------------------------------------------------------------------------------------


def test_categorical_log_prob_entropy_mode_and_samples():
    rng = np.random.default_rng(8)
    logits = rng.normal(size=(4, 6)) * 2
    dist = rl.Categorical(jnp.asarray(logits, jnp.float32))
    actions = np.array([0, 5, 2, 3])
    ref_lp = scipy.special.log_softmax(logits, axis=-1)[np.arange(4), actions]
    np.testing.assert_allclose(dist.log_prob(jnp.asarray(actions)), ref_lp, rtol=1e-5)
    probs = scipy.special.softmax(logits, axis=-1)
    np.testing.assert_allclose(dist.entropy(), scipy.stats.entropy(probs, axis=-1), rtol=1e-5)
    np.testing.assert_array_equal(dist.mode(), logits.argmax(-1))
    np.testing.assert_array_equal(dist.postprocess(jnp.asarray(actions)), actions)

    # empirical frequencies of many seeded draws match softmax(logits)
    keys = jax.random.split(jax.random.key(0), 20000)
    draws = np.asarray(jax.vmap(dist.sample)(keys))  # (N, 4)
    assert draws.dtype == np.int32
    freq = np.stack([(draws == k).mean(0) for k in range(6)], -1)
    np.testing.assert_allclose(freq, probs, atol=0.015)

    # a masked-out action (-inf logit) gets probability 0 and the entropy stays finite and exact
    masked = rl.Categorical(jnp.asarray([[0.0, -jnp.inf, 0.0]]))
    np.testing.assert_allclose(masked.entropy(), [math.log(2.0)], rtol=1e-6)
    assert np.isneginf(masked.log_prob(jnp.asarray([1])))[0]

    with pytest.raises(ValueError, match=r"actions must have shape \(4,\)"):
        dist.log_prob(jnp.zeros((4, 1), jnp.int32))


def test_clipped_gaussian_log_prob_entropy_postprocess():
    rng = np.random.default_rng(9)
    loc = rng.normal(size=(5, 3))
    scale = rng.uniform(0.2, 2.0, size=(5, 3))
    dist = rl.ClippedGaussian(*f32(loc, scale))
    x = rng.normal(size=(5, 3)) * 2
    ref = scipy.stats.norm.logpdf(x, loc, scale).sum(-1)
    np.testing.assert_allclose(dist.log_prob(f32(x)[0]), ref, rtol=1e-5)
    np.testing.assert_allclose(dist.entropy(), scipy.stats.norm.entropy(loc, scale).sum(-1), rtol=1e-5)
    np.testing.assert_allclose(dist.postprocess(f32(x)[0]), np.clip(x, -1, 1), rtol=1e-6)
    np.testing.assert_array_equal(dist.mode(), np.asarray(f32(loc)[0]))
    # per-dimension bounds as hashable tuples
    d2 = rl.ClippedGaussian(*f32(loc, scale), low=(-0.5, -1.0, 0.0), high=(0.5, 2.0, 0.1))
    np.testing.assert_allclose(d2.postprocess(f32(x)[0]), np.clip(x, [-0.5, -1.0, 0.0], [0.5, 2.0, 0.1]), rtol=1e-6)
    # state-independent scale (A,) broadcasts against loc (B, A)
    d3 = rl.ClippedGaussian(f32(loc)[0], f32(scale[0])[0])
    np.testing.assert_allclose(
        d3.log_prob(f32(x)[0]), scipy.stats.norm.logpdf(x, loc, scale[0]).sum(-1), rtol=1e-5
    )
    with pytest.raises(ValueError, match=r"x must have the distribution's shape \(5, 3\)"):
        dist.log_prob(jnp.zeros((5, 2)))


def test_tanh_gaussian_log_prob_matches_naive_and_is_stable():
    rng = np.random.default_rng(10)
    loc = rng.normal(size=(4, 3))
    scale = rng.uniform(0.3, 1.5, size=(4, 3))
    dist = rl.TanhGaussian(*f32(loc, scale))
    u = rng.uniform(-3, 3, size=(4, 3))
    naive = (scipy.stats.norm.logpdf(u, loc, scale) - np.log(1 - np.tanh(u) ** 2)).sum(-1)
    np.testing.assert_allclose(dist.log_prob(f32(u)[0]), naive, rtol=1e-5, atol=1e-5)

    # |u| = 20: 1 - tanh(u)^2 underflows to 0 in float32, the stable form is finite and correct;
    # for large |u|, log(1 - tanh(u)^2) = 2 (log 2 - |u| - log(1 + e^{-2|u|})) ≈ 2 (log 2 - |u|)
    big = np.array([[20.0, -20.0, 0.0]])
    d1 = rl.TanhGaussian(jnp.zeros((1, 3)), jnp.ones((1, 3)))
    lp = float(d1.log_prob(jnp.asarray(big, jnp.float32))[0])
    expected = scipy.stats.norm.logpdf(big).sum() - 2 * (math.log(2) - 20) * 2
    assert math.isfinite(lp)
    np.testing.assert_allclose(lp, expected, rtol=1e-6)
    with np.errstate(divide="ignore"):  # the naive float32 form really fails
        assert np.isinf(np.log(1 - np.tanh(np.float32(20.0)) ** 2))
    g = jax.grad(lambda x: d1.log_prob(x).sum())(jnp.asarray(big, jnp.float32))
    assert np.all(np.isfinite(np.asarray(g)))

    np.testing.assert_array_equal(dist.mode(), np.asarray(f32(loc)[0]))
    np.testing.assert_allclose(dist.postprocess(f32(u)[0]), np.tanh(u), rtol=1e-6)


def test_gaussian_samples_match_loc_and_scale():
    loc = jnp.asarray([[0.5, -2.0, 3.0]])
    scale = jnp.asarray([[0.1, 1.0, 2.5]])
    keys = jax.random.split(jax.random.key(1), 20000)
    for cls in (rl.TanhGaussian, rl.ClippedGaussian):
        dist = cls(loc, scale)
        s = np.asarray(jax.vmap(dist.sample)(keys))[:, 0]
        np.testing.assert_allclose(s.mean(0), loc[0], atol=0.05)
        np.testing.assert_allclose(s.std(0), scale[0], rtol=0.03)
        # the env action lies in the bounds
        a = np.asarray(dist.postprocess(jnp.asarray(s)))
        assert a.min() >= -1.0 and a.max() <= 1.0


def test_tanh_gaussian_entropy_estimate_is_unbiased():
    loc, scale = 0.7, 0.9
    dist = rl.TanhGaussian(jnp.asarray([[loc, -loc]]), jnp.asarray([[scale, scale]]))
    keys = jax.random.split(jax.random.key(2), 40000)
    est = np.asarray(jax.vmap(dist.entropy)(keys))[:, 0]
    # reference: H[tanh U] = H[U] + E[log(1 - tanh(U)^2)], the expectation by fine quadrature in float64
    grid = np.linspace(loc - 12 * scale, loc + 12 * scale, 200001)
    dens = scipy.stats.norm.pdf(grid, loc, scale)
    e_logdet = np.trapezoid(dens * np.log1p(-np.tanh(grid) ** 2), grid)
    h_true = 2 * (scipy.stats.norm.entropy(loc, scale) + e_logdet)  # both dims have the same entropy
    se = est.std() / math.sqrt(len(est))
    assert abs(est.mean() - h_true) < 4 * se + 1e-3
    # one sample: closed-form Gaussian entropy plus log|d tanh/du| at the raw sample drawn with that key
    k = jax.random.key(3)
    u = np.asarray(dist.sample(k), np.float64)
    one = 2 * scipy.stats.norm.entropy(loc, scale) + np.log1p(-np.tanh(u) ** 2).sum(-1)
    np.testing.assert_allclose(dist.entropy(k), one, rtol=1e-5)
    # it is reparameterised: saturating the mean lowers the entropy, and the gradient says so
    grad_loc = jax.grad(lambda m: rl.TanhGaussian(m, jnp.full((1, 2), scale)).entropy(k).sum())(
        jnp.asarray([[2.0, 2.0]])
    )
    assert np.all(np.asarray(grad_loc) < 0)
    with pytest.raises(ValueError, match="PRNG key is required"):
        dist.entropy()


def test_gaussian_scale():
    raw = jnp.asarray([-30.0, 0.0, 2.0])
    np.testing.assert_allclose(
        rl.gaussian_scale(raw), np.log1p(np.exp([-30.0, 0.0, 2.0])) + 1e-3, rtol=1e-5
    )
    np.testing.assert_allclose(
        rl.gaussian_scale(raw, kind="exp", min_scale=0.01), np.exp([-30.0, 0.0, 2.0]) + 0.01, rtol=1e-5
    )
    assert float(rl.gaussian_scale(jnp.asarray(-1e4))) >= 1e-3
    with pytest.raises(ValueError, match="kind must be 'softplus' or 'exp'"):
        rl.gaussian_scale(raw, kind="relu")


def test_distributions_are_pytrees_returnable_from_jit():
    @jax.jit
    def make(x):
        return (
            rl.Categorical(x),
            rl.TanhGaussian(x, rl.gaussian_scale(x)),
            rl.ClippedGaussian(x, rl.gaussian_scale(x), low=-2.0, high=2.0),
        )

    x = jnp.asarray([[0.3, -0.2, 1.0]])
    cat, tg, cg = make(x)
    assert isinstance(cat, rl.Categorical) and isinstance(tg, rl.TanhGaussian)
    assert cg.low == -2.0 and cg.high == 2.0  # static fields survive the jit boundary

    @jax.jit
    def use(key, dists):
        cat, tg, cg = dists
        a, lp = tg.sample_and_log_prob(key)
        return cat.sample(key), cat.log_prob(cat.mode()), a, lp, tg.entropy(key), cg.entropy(), cg.postprocess(a * 9)

    outs = use(jax.random.key(4), (cat, tg, cg))
    np.testing.assert_allclose(outs[3], tg.log_prob(outs[2]), rtol=1e-5)
    np.testing.assert_allclose(outs[1], scipy.special.log_softmax(np.asarray(x), -1).max(-1), rtol=1e-5)
    assert np.abs(np.asarray(outs[6])).max() <= 2.0


# ------------------------------------------------------------------------------------------------
# running statistics
# ------------------------------------------------------------------------------------------------


def test_running_stats_equal_numpy_over_concatenation():
    rng = np.random.default_rng(11)
    batches = [
        rng.normal(2.0, 3.0, size=(3, 4)),
        rng.normal(-1.0, 0.5, size=(7, 2, 4)),  # two leading batch dims
        rng.normal(5.0, 1.0, size=(1, 4)),
        rng.normal(0.0, 10.0, size=(50, 4)),
    ]
    stats = rl.running_stats_init(4)
    np.testing.assert_allclose(rl.normalize(stats, jnp.ones((2, 4))), np.ones((2, 4)), rtol=1e-6)  # identity
    update = jax.jit(rl.running_stats_update)
    for b in batches:
        stats = update(stats, jnp.asarray(b, jnp.float32))
    allx = np.concatenate([b.reshape(-1, 4) for b in batches])
    np.testing.assert_allclose(stats.mean, allx.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(stats.var, allx.var(0), rtol=1e-5)
    assert float(stats.count) == len(allx) == 68

    # eager gives the same as jit
    eager = rl.running_stats_init((4,))
    for b in batches:
        eager = rl.running_stats_update(eager, jnp.asarray(b, jnp.float32))
    np.testing.assert_allclose(eager.mean, stats.mean, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(eager.var, stats.var, rtol=1e-6)

    # merge of two independent summaries equals one summary over everything
    s1 = rl.running_stats_update(rl.running_stats_init(4), jnp.asarray(allx[:20], jnp.float32))
    s2 = rl.running_stats_update(rl.running_stats_init(4), jnp.asarray(allx[20:], jnp.float32))
    merged = rl.running_stats_merge(s1, s2)
    np.testing.assert_allclose(merged.mean, allx.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(merged.var, allx.var(0), rtol=1e-5)


def test_running_stats_mask_normalize_denormalize():
    rng = np.random.default_rng(12)
    x1 = rng.normal(1.0, 2.0, size=(6, 2, 3))
    m1 = rng.random(6) < 0.5
    m1[0] = True
    x2 = rng.normal(-3.0, 1.0, size=(9, 2, 3))
    m2 = rng.random(9) < 0.5
    stats = rl.running_stats_init((2, 3))
    stats = rl.running_stats_update(stats, jnp.asarray(x1, jnp.float32), mask=jnp.asarray(m1))
    stats = rl.running_stats_update(stats, jnp.asarray(x2, jnp.float32), mask=jnp.asarray(m2))
    # an all-masked batch changes nothing
    before = stats
    stats = rl.running_stats_update(stats, jnp.full((4, 2, 3), 1e6, jnp.float32), mask=jnp.zeros(4, bool))
    np.testing.assert_array_equal(stats.mean, before.mean)
    valid = np.concatenate([x1[m1], x2[m2]])
    np.testing.assert_allclose(stats.mean, valid.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(stats.var, valid.var(0), rtol=1e-5)
    assert float(stats.count) == len(valid)

    y = rng.normal(size=(5, 2, 3)) * 3
    z = rl.normalize(stats, jnp.asarray(y, jnp.float32), clip=None)
    np.testing.assert_allclose(z, (y - valid.mean(0)) / np.sqrt(valid.var(0) + 1e-8), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(rl.denormalize(stats, z), y, rtol=1e-5, atol=1e-5)
    far = rl.normalize(stats, jnp.full((2, 3), 1e5), clip=10.0)
    np.testing.assert_array_equal(far, np.full((2, 3), 10.0))

    with pytest.raises(ValueError, match=r"batch must have shape \(\.\.\., 2, 3\)"):
        rl.running_stats_update(stats, jnp.zeros((4, 3, 2)))
    with pytest.raises(ValueError, match=r"mask must have the batch's leading shape \(4,\)"):
        rl.running_stats_update(stats, jnp.zeros((4, 2, 3)), mask=jnp.ones(5))
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 2, 3\)"):
        rl.normalize(stats, jnp.zeros((3,)))


def test_running_stats_exact_with_sharded_batch():
    """Run in a subprocess with 2 fake CPU devices so the batch really is split across devices."""
    code = textwrap.dedent(
        """
        import numpy as np, jax, jax.numpy as jnp
        from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
        from jaxprior.core import rl
        assert len(jax.devices()) == 2, jax.devices()
        mesh = Mesh(np.array(jax.devices()), ("batch",))
        x = np.random.default_rng(0).normal(3.0, 2.0, size=(64, 5)).astype(np.float32)
        xs = jax.device_put(x, NamedSharding(mesh, P("batch", None)))
        assert len(xs.sharding.device_set) == 2
        s = jax.jit(rl.running_stats_update)(rl.running_stats_init(5), xs)
        np.testing.assert_allclose(s.mean, x.astype(np.float64).mean(0), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(s.var, x.astype(np.float64).var(0), rtol=1e-5)
        assert float(s.count) == 64
        print("SHARDED_OK")
        """
    )
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    env["JAX_PLATFORMS"] = "cpu"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "SHARDED_OK" in proc.stdout
