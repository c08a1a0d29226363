"""Tests of the DART VQ-VAE tokenizer (jaxprior.dart.tokenizer) and its perceptual term (perceptual.py)."""

import dataclasses
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import dart as dart_presets
from jaxprior.core import config as cfglib
from jaxprior.core import vq
from jaxprior.dart import perceptual as perc
from jaxprior.dart import tokenizer


def _moving_squares(n: int, size: int, seed: int = 0) -> np.ndarray:
    """``n`` uint8 frames: three coloured squares moving linearly over a smooth two-colour background."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size]
    bg = np.stack([20 + 40 * yy / size, 30 + 0 * xx, 60 + 60 * xx / size], axis=-1)
    colours = np.array([[230, 40, 40], [40, 220, 60], [240, 220, 30]])
    side = size // 6
    start = rng.integers(0, size - side, size=(3, 2))
    vel = rng.uniform(-2.5, 2.5, size=(3, 2))
    out = np.zeros((n, size, size, 3), np.uint8)
    for t in range(n):
        img = bg.copy()
        for j, c in enumerate(colours):
            y, x = ((start[j] + t * vel[j]) % (size - side)).astype(int)
            img[y : y + side, x : x + side] = c
        out[t] = img
    return out


@pytest.fixture(scope="module")
def tiny():
    """The 64×64 tiny preset (16 tokens, N = 32, d = 16) and fresh weights."""
    cfg = dart_presets.tokenizer_tiny()
    tok = tokenizer.Tokenizer(cfg)
    return tok, tok.init(jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def micro():
    """16×16 frames, two downsamplings → still a 4×4 grid of 16 tokens; cheap to compile."""
    cfg = dart_presets.tokenizer_tiny(
        image_size=16, num_down=2, channel_mult=(1, 1, 1), base_channels=4, attn_resolutions=(), norm_groups=2
    )
    return cfg


# ----------------------------------------------------------------------------------------------
# configs


def test_paper_config_matches_table_3_6():
    cfg = dart_presets.tokenizer_paper()
    assert cfg.image_size == 64 and cfg.channels == 3
    assert cfg.num_down == 4 and cfg.grid == 4 and cfg.tokens_per_frame == 16  # K = 16
    assert cfg.codebook_size == 512 and cfg.embed_dim == 512
    assert cfg.num_res_blocks == 2 and cfg.attn_resolutions == (8, 16)
    assert cfg.activation == "swish" and cfg.learning_rate == 1e-4 and cfg.batch_size == 64
    assert cfglib.fields_without_doc(tokenizer.TokenizerConfig) == []
    # the paper model is constructible (shape-only, no compute)
    st = jax.eval_shape(lambda k: tokenizer.init(k, cfg), jax.random.PRNGKey(0))
    assert st.codebook.codes.shape == (512, 512)
    assert 2_000_000 < tokenizer.param_count(st.params) < 5_000_000


def test_config_rejects_inconsistent_levels():
    with pytest.raises(cfglib.ConfigError, match="channel_mult needs num_down"):
        dart_presets.tokenizer_tiny(num_down=3)
    with pytest.raises(cfglib.ConfigError, match="divisible"):
        dart_presets.tokenizer_tiny(image_size=60)


# ----------------------------------------------------------------------------------------------
# shapes and input checks


def test_encode_decode_shapes(tiny):
    tok, st = tiny
    frames = jnp.asarray(_moving_squares(6, 64).reshape(2, 3, 64, 64, 3))
    tokens = tok.encode(st.params, st.codebook, frames)
    assert tokens.shape == (2, 3, 16) and tokens.dtype == jnp.int32
    assert int(tokens.min()) >= 0 and int(tokens.max()) < 32
    # tokens are the nearest codes of the encoder's latents, row-major over the 4×4 grid
    z = tok.encode_latents(st.params, frames)
    assert z.shape == (2, 3, 4, 4, 16)
    ref = vq.quantize(st.codebook, z).indices.reshape(2, 3, 16)
    np.testing.assert_array_equal(np.asarray(tokens), np.asarray(ref))
    emb = tok.embed_tokens(st.codebook, tokens)
    assert emb.shape == (2, 3, 4, 4, 16)
    np.testing.assert_array_equal(np.asarray(emb[1, 2, 0, 3]), np.asarray(st.codebook.codes[tokens[1, 2, 3]]))
    out = tok.decode(st.params, st.codebook, tokens)
    assert out.shape == (2, 3, 64, 64, 3) and out.dtype == jnp.float32
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0


def test_bad_input_rejected(tiny):
    tok, st = tiny
    with pytest.raises(ValueError, match=r"frames must have shape \(\.\.\., 64, 64, 3\), got shape \(2, 64, 63, 3\)"):
        tok.encode(st.params, st.codebook, jnp.zeros((2, 64, 63, 3), jnp.uint8))
    with pytest.raises(ValueError, match="uint8 .* or float in \\[0, 1\\], got dtype int32"):
        tok.encode(st.params, st.codebook, jnp.zeros((2, 64, 64, 3), jnp.int32))
    with pytest.raises(ValueError, match="float frames must lie in \\[0, 1\\]"):
        tok.loss(st.params, st.codebook, jnp.full((1, 64, 64, 3), 255.0), jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"tokens must have shape \(\.\.\., 16\), got shape \(2, 15\)"):
        tok.decode(st.params, st.codebook, jnp.zeros((2, 15), jnp.int32))
    with pytest.raises(ValueError, match=r"token ids must lie in \[0, 32\)"):
        tok.decode(st.params, st.codebook, jnp.full((1, 16), 32, jnp.int32))
    with pytest.raises(ValueError, match="integer ids"):
        tok.embed_tokens(st.codebook, jnp.zeros((16,), jnp.float32))
    other = vq.init(jax.random.PRNGKey(0), 8, 16, initial_slice_size=8)
    with pytest.raises(ValueError, match=r"codebook.codes must have shape \(32, 16\)"):
        tok.encode(st.params, other, jnp.zeros((1, 64, 64, 3), jnp.uint8))
    with pytest.raises(ValueError, match="needs perceptual_params"):
        tokenizer.Tokenizer(dart_presets.tokenizer_tiny(perceptual=perc.PerceptualConfig(kind="learned")))


# ----------------------------------------------------------------------------------------------
# training


def test_training_lowers_reconstruction_loss():
    """60 Adam steps on moving squares (32×32 variant of the tiny preset, 16 tokens) cut L1 by > 4×.

    Losses are the train-step metrics, computed on each batch before its update (no extra compile);
    step 0 is the untrained model, the last 10 steps average over batches the step did not fit yet.
    """
    cfg = dart_presets.tokenizer_tiny(image_size=32, num_down=3, channel_mult=(1, 1, 1, 1))
    tok = tokenizer.Tokenizer(cfg)
    frames = jnp.asarray(_moving_squares(32, 32, seed=1))
    state = tok.init_train(jax.random.PRNGKey(1))
    codes0 = state.codebook.codes
    keys = jax.random.split(jax.random.PRNGKey(2), 60)
    batches = np.random.default_rng(0).integers(0, 32, size=(60, 8))
    hist = []
    for i in range(60):
        state, m = tok.train_step(state, frames[batches[i]], keys[i])
        hist.append((float(m["reconstruction"]), float(m["perceptual"]), float(m["grad_norm"])))
    hist = np.array(hist)
    assert int(state.step) == 60
    assert hist[-10:, 0].mean() < hist[0, 0] / 4.0, hist[:, 0]
    assert hist[-10:, 1].mean() < hist[0, 1], hist[:, 1]
    assert np.all(np.isfinite(hist)) and float(m["perplexity"]) >= 1.0
    # gradient-mode codebook training moved the codes
    assert float(jnp.max(jnp.abs(state.codebook.codes - codes0))) > 0


def test_ema_mode_and_straight_through_gradient(micro):
    """EMA codebook, β = 0, no perceptual term: the total loss is the reconstruction alone, whose only
    path to the encoder is the straight-through estimator z + sg(e − z); so a nonzero encoder
    gradient means straight-through works (with z_q = e the encoder would get exactly 0)."""
    cfg = dataclasses.replace(micro, codebook_update="ema", commitment_weight=0.0, perceptual_weight=0.0)
    tok = tokenizer.Tokenizer(cfg)
    state = tok.init_train(jax.random.PRNGKey(4))
    frames = jnp.asarray(_moving_squares(8, 16, seed=3))
    new, m = tok.train_step(state, frames, jax.random.PRNGKey(0))
    np.testing.assert_allclose(float(m["total"]), float(m["reconstruction"]), rtol=1e-6)
    assert float(m["grad_norm_encoder"]) > 1e-6 and float(m["grad_norm_decoder"]) > 1e-6
    enc_change = max(
        float(jnp.max(jnp.abs(a - b)))
        for a, b in zip(jax.tree.leaves(new.params["encoder"]), jax.tree.leaves(state.params["encoder"]))
    )
    assert enc_change > 0.0
    # the codes move by EMA only (usage counts all 8·16 tokens of the batch)
    assert int(new.codebook.usage.sum()) == 8 * 16
    assert float(jnp.max(jnp.abs(new.codebook.ema_count - state.codebook.ema_count))) > 0
    assert float(jnp.max(jnp.abs(new.codebook.codes - state.codebook.codes))) > 0
    # EMA bookkeeping: Σ N_i decays by λ and gains (1 − λ)·(#tokens) (vq.ema_update)
    lam = cfg.ema_decay
    expect = lam * float(state.codebook.ema_count.sum()) + (1 - lam) * 8 * 16
    np.testing.assert_allclose(float(new.codebook.ema_count.sum()), expect, rtol=1e-5)


# ----------------------------------------------------------------------------------------------
# perceptual term


@pytest.mark.parametrize("kind", ["filters", "random"])
def test_perceptual_zero_for_identical_and_grows_with_distortion(kind):
    cfg = perc.PerceptualConfig(kind=kind)
    params = perc.init_params(cfg, (32, 32, 3))
    x = jnp.asarray(_moving_squares(4, 32, seed=4), jnp.float32) / 255.0
    noise = jax.random.normal(jax.random.PRNGKey(0), x.shape)
    d0 = perc.distance(cfg, params, x, x)
    assert d0.shape == (4,)
    np.testing.assert_array_equal(np.asarray(d0), 0.0)
    ds = [perc.distance(cfg, params, x, jnp.clip(x + s * noise, 0.0, 1.0)) for s in (0.02, 0.08, 0.3)]
    for lo, hi in zip(ds, ds[1:]):
        assert np.all(np.asarray(hi) > np.asarray(lo)), ds
    # a shifted copy (the squares moved by 2 px) is far from the original too
    shifted = jnp.roll(x, 2, axis=2)
    assert np.all(np.asarray(perc.distance(cfg, params, x, shifted)) > np.asarray(ds[0]))


def test_filter_bank_is_linear():
    """The default 'filters' distance is the L1 of a linear map, so doubling the error doubles it."""
    cfg = perc.PerceptualConfig()
    x = jnp.asarray(_moving_squares(2, 32, seed=5), jnp.float32) / 255.0
    delta = 0.05 * jax.random.normal(jax.random.PRNGKey(1), x.shape)
    d1 = perc.distance(cfg, {}, x, x + delta)
    d2 = perc.distance(cfg, {}, x, x + 2.0 * delta)
    np.testing.assert_allclose(np.asarray(d2), 2.0 * np.asarray(d1), rtol=1e-4)


def test_learned_feature_net_trains_and_plugs_in(micro):
    cfg = perc.PerceptualConfig(kind="learned", channels=(8, 16))
    frames = _moving_squares(16, 16, seed=6)
    params, losses = perc.train_feature_net(cfg, jax.random.PRNGKey(0), frames, steps=40, batch_size=8, patch=4)
    assert losses.shape == (40,)
    assert losses[-10:].mean() < 0.8 * losses[:10].mean()
    x = jnp.asarray(frames[:2], jnp.float32) / 255.0
    assert np.all(np.asarray(perc.distance(cfg, params, x, x)) < 1e-6)  # float round-off of two conv calls
    assert np.all(np.asarray(perc.distance(cfg, params, x, jnp.clip(x + 0.2, 0, 1))) > 0.0)
    tok = tokenizer.Tokenizer(dataclasses.replace(micro, perceptual=cfg), perceptual_params=params)
    st = tok.init(jax.random.PRNGKey(0))
    _, m = tok.loss(st.params, st.codebook, jnp.asarray(frames[:2]), jax.random.PRNGKey(0))
    assert float(m["perceptual"]) > 0.0
    with pytest.raises(ValueError, match="kind must be 'learned'"):
        perc.train_feature_net(perc.PerceptualConfig(), jax.random.PRNGKey(0), frames, steps=1)


def test_perceptual_weight_zero_disables_term(micro):
    tok = tokenizer.Tokenizer(dataclasses.replace(micro, perceptual_weight=0.0))
    st = tok.init(jax.random.PRNGKey(0))
    total, m = tok.loss(st.params, st.codebook, jnp.asarray(_moving_squares(2, 16)), jax.random.PRNGKey(0))
    assert float(m["perceptual"]) == 0.0
    expect = m["reconstruction"] + m["codebook"] + 0.25 * m["commitment"]
    np.testing.assert_allclose(float(total), float(expect), rtol=1e-6)


def test_bfloat16_compute_matches_float32_and_trains(micro):
    """``dtype='bfloat16'``: same parameters, latents within bf16 rounding of the float32 pass, float32
    outputs, and a few train steps still lower the reconstruction loss."""
    f32 = tokenizer.Tokenizer(micro)
    b16 = tokenizer.Tokenizer(dataclasses.replace(micro, dtype="bfloat16"))
    st = f32.init_train(jax.random.PRNGKey(4))
    frames = jnp.asarray(_moving_squares(8, 16, seed=3))
    z32 = np.asarray(f32.encode_latents(st.params, frames))
    z16 = b16.encode_latents(st.params, frames)
    assert z16.dtype == jnp.float32 and z16.shape == z32.shape
    rel = np.linalg.norm(np.asarray(z16) - z32) / np.linalg.norm(z32)
    assert 0 < rel < 3e-2, rel  # bf16 has an 8-bit mantissa: rounding is visible but small
    out = b16.decode(st.params, st.codebook, b16.encode(st.params, st.codebook, frames))
    assert out.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(out)))
    losses = []
    for i in range(25):
        st, m = b16.train_step(st, frames, jax.random.PRNGKey(i))
        losses.append(float(m["reconstruction"]))
    assert np.all(np.isfinite(losses)) and np.mean(losses[-5:]) < 0.7 * losses[0], losses
