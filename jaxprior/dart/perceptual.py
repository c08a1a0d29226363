"""Perceptual distance for the DART image tokenizer (thesis §3.3.1; Esser, Rombach & Ommer 2021).

The thesis adds a *perceptual loss* to the VQ-VAE objective "to enable the encoder to capture
high-level features" (§3.3.1). IRIS (Micheli et al. 2023), on which DART builds, uses LPIPS
(Zhang et al. 2018): ImageNet-trained VGG-16 features, unit-normalised over channels, compared with
learned per-channel weights. No pretrained network can be fetched on the machines this project runs
on, so **none of the options below is VGG-LPIPS**, and figures obtained with them are not comparable
to the thesis' perceptual-loss values.

The distance is the LPIPS *form* with a generic feature network ``F`` of ``L`` stages::

    d(x, x̂) = Σ_l mean_{h,w,c} | n(F_l(x)) − n(F_l(x̂)) |

with ``n`` the per-pixel unit normalisation over channels of LPIPS (``f / sqrt(Σ_c f_c² + eps)``) for
network features, and the identity for the linear filter bank. Deviations from LPIPS: an L1 instead of
a squared difference and uniform instead of learned channel weights (the learned weights of LPIPS are
fitted to human judgements, which we do not have).

Feature networks (``PerceptualConfig.kind``):

* ``"filters"`` (default): a fixed, parameter-free multi-scale filter bank: on each level of a Gaussian
  pyramid (5-tap binomial blur, then 2× subsampling; Burt & Adelson 1983) the horizontal and vertical
  Sobel gradients and the Laplacian band ``I − blur(I)`` of every colour channel. This is an L1 loss on
  edges and band-pass detail at several scales, in the family of the Laplacian-pyramid loss of
  Bojanowski et al. (2018). Default because it needs no data, no training and no seed, is exactly
  linear in the image (so the loss is 0 for identical images and scales with the error), and targets
  what blurs first in a VQ-VAE reconstruction of Atari frames: thin sprites and edges.
* ``"random"``: a small convolutional net (3×3 stride-2 convolutions + leaky ReLU) with fixed
  He-normal weights drawn from ``seed``: nonlinear multi-scale features without training.
* ``"learned"``: the same net, trained by us, self-supervised, on frames the caller provides
  (:func:`train_feature_net`): a masked-denoising autoencoder whose decoder sees only the deepest
  feature map, so the features must carry the content of the frame. Needs a pre-training phase on
  environment frames, hence not the default.

Everything on the hot path is pure and jit/vmap-able; feature parameters are an ordinary pytree that
the tokenizer closes over as constants (no gradient flows into them).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxprior.core import config as cfglib
from jaxprior.core.config import field

__all__ = [
    "PerceptualConfig",
    "FeatureNet",
    "init_module",
    "init_params",
    "features",
    "distance",
    "train_feature_net",
]

# 5-tap binomial kernel (1 4 6 4 1)/16 of the Gaussian pyramid (Burt & Adelson 1983).
_BINOMIAL = np.array([1.0, 4.0, 6.0, 4.0, 1.0], np.float32) / 16.0
_SOBEL_X = np.array([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]], np.float32) / 8.0


@dataclasses.dataclass(frozen=True)
class PerceptualConfig:
    """Feature network of the perceptual distance (see the module docstring; not VGG-LPIPS)."""

    kind: Literal["filters", "random", "learned"] = field(
        "filters",
        doc="Feature net: fixed multi-scale Sobel/Laplacian bank, seeded random convnet, or a convnet "
        "trained self-supervised on caller frames (train_feature_net).",
    )
    levels: int = field(3, doc="Pyramid levels of the 'filters' bank (level l has resolution H/2^l).", low=1)
    channels: tuple[int, ...] = field(
        (16, 32, 64), doc="Widths of the stride-2 conv stages of the 'random'/'learned' net (one feature map each).", low=1
    )
    seed: int = field(0, doc="Seed of the 'random' net's fixed weights (and the init of a 'learned' one).", low=0)
    normalize: bool = field(
        True, doc="Unit-normalise network feature maps over channels per pixel (LPIPS); not applied to 'filters'."
    )
    norm_eps: float = field(1e-6, doc="eps inside sqrt(sum_c f_c^2 + eps) of the channel normalisation.", low=1e-12)

    def __post_init__(self):
        cfglib.validate(self)


# ----------------------------------------------------------------------------------------------
# feature networks


class FeatureNet(nn.Module):
    """Stride-2 conv stages; returns the activation of every stage (input in [0, 1], NHWC).

    Initialise with :func:`init_params` (He-normal from the config seed), not ``FeatureNet.init``.
    """

    channels: tuple[int, ...]

    @nn.compact
    def __call__(self, x: jax.Array) -> list[jax.Array]:
        h = 2.0 * x - 1.0
        outs = []
        for i, c in enumerate(self.channels):
            h = nn.Conv(c, (3, 3), strides=(2, 2), padding="SAME", name=f"conv{i}")(h)
            h = nn.leaky_relu(h, 0.2)
            outs.append(h)
        return outs


class _DenoiseHead(nn.Module):
    """Decoder of the self-supervised pre-training: deepest feature map back to the RGB frame."""

    channels: tuple[int, ...]
    out_channels: int

    @nn.compact
    def __call__(self, f: jax.Array) -> jax.Array:
        h = f
        for i, c in enumerate(reversed(self.channels)):
            b, hh, ww, _ = h.shape
            h = jax.image.resize(h, (b, 2 * hh, 2 * ww, h.shape[-1]), "nearest")
            h = nn.Conv(c, (3, 3), padding="SAME", name=f"conv{i}")(h)
            h = nn.leaky_relu(h, 0.2)
        return nn.Conv(self.out_channels, (3, 3), padding="SAME", name="out")(h)


def _blur(x: jax.Array) -> jax.Array:
    """Separable binomial blur of NHWC ``x`` per channel, reflect-padded."""
    c = x.shape[-1]
    k = jnp.asarray(_BINOMIAL)
    xp = jnp.pad(x, ((0, 0), (2, 2), (2, 2), (0, 0)), mode="reflect")
    kh = jnp.tile(k.reshape(5, 1, 1, 1), (1, 1, 1, c))
    kw = jnp.tile(k.reshape(1, 5, 1, 1), (1, 1, 1, c))
    dn = ("NHWC", "HWIO", "NHWC")
    y = jax.lax.conv_general_dilated(xp, kh, (1, 1), "VALID", dimension_numbers=dn, feature_group_count=c)
    return jax.lax.conv_general_dilated(y, kw, (1, 1), "VALID", dimension_numbers=dn, feature_group_count=c)


def _filter_bank(x: jax.Array, levels: int) -> list[jax.Array]:
    """Per pyramid level: Sobel-x, Sobel-y and Laplacian band of each channel (``3C`` maps)."""
    c = x.shape[-1]
    sx = jnp.asarray(_SOBEL_X)
    # feature_group_count=c with 2c outputs: group g (input channel g) owns outputs 2g (Sobel-x) and
    # 2g+1 (Sobel-y), so the HWIO kernel repeats [x, y] c times along O.
    kern = jnp.tile(jnp.stack([sx, sx.T], axis=-1), (1, 1, c)).reshape(3, 3, 1, 2 * c)
    dn = ("NHWC", "HWIO", "NHWC")
    outs = []
    img = x
    for level in range(levels):
        blurred = _blur(img)
        xp = jnp.pad(img, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="reflect")
        grads = jax.lax.conv_general_dilated(xp, kern, (1, 1), "VALID", dimension_numbers=dn, feature_group_count=c)
        outs.append(jnp.concatenate([grads, img - blurred], axis=-1))
        if level + 1 < levels:
            img = blurred[:, ::2, ::2, :]
    return outs


# ----------------------------------------------------------------------------------------------
# public functions


def init_module(key: jax.Array, module: nn.Module, *example: jax.ShapeDtypeStruct, gain: float = 1.0) -> Any:
    """``params`` of a Flax module of Conv/Dense/GroupNorm layers, drawn without Flax's initialisers.

    The tree comes from ``jax.eval_shape(module.init, ...)`` (no compute). Values: every ``kernel``
    ``gain · N(0, 1) / sqrt(fan_in)`` (fan-in = product of all axes but the last; gain 1 is Flax's
    default LeCun-normal, untruncated, gain √2 He-normal), ``scale`` 1, everything else 0. All kernels
    are cut from one normal draw: each of Flax's per-layer initialisers costs XLA a threefry compile
    of its own (seconds each on CPU). Eagerly the slicing happens on the host; under ``jit``/``vmap``
    it is traced with ``jnp``.
    """
    shapes = jax.eval_shape(lambda k, *a: module.init(k, *a)["params"], key, *example)
    leaves, treedef = jax.tree_util.tree_flatten_with_path(shapes)
    names = [str(getattr(path[-1], "key", path[-1])) for path, _ in leaves]
    total = sum(int(np.prod(s.shape)) for (_, s), nm in zip(leaves, names) if nm == "kernel")
    noise = jax.random.normal(key, (max(total, 1),), jnp.float32)
    try:
        noise, xp = np.asarray(noise), np
    except jax.errors.JAXTypeError:
        xp = jnp
    out, offset = [], 0
    for (_, s), nm in zip(leaves, names):
        if nm == "kernel":
            size = int(np.prod(s.shape))
            std = np.float32(gain / np.sqrt(np.prod(s.shape[:-1])))
            out.append(noise[offset : offset + size].reshape(s.shape) * std)
            offset += size
        elif nm == "scale":
            out.append(xp.ones(s.shape, s.dtype))
        else:
            out.append(xp.zeros(s.shape, s.dtype))
    if xp is np:
        out = [jnp.asarray(a) for a in out]
    return jax.tree_util.tree_unflatten(treedef, out)


def init_params(cfg: PerceptualConfig, image_shape: tuple[int, int, int] = (64, 64, 3)) -> Any:
    """Feature parameters for ``cfg``: ``{}`` for ``'filters'``; He-normal convnet weights from ``seed``.

    For ``'learned'`` these are the *untrained* starting weights: pass them through
    :func:`train_feature_net` before use.
    """
    if cfg.kind == "filters":
        return {}
    x = jax.ShapeDtypeStruct((1, *tuple(image_shape)), jnp.float32)
    return init_module(jax.random.PRNGKey(cfg.seed), FeatureNet(cfg.channels), x, gain=float(np.sqrt(2.0)))


def _check_images(x: jax.Array, name: str, fn: str) -> jax.Array:
    x = jnp.asarray(x)
    if x.ndim < 3:
        raise ValueError(f"perceptual.{fn}: {name} must have shape (..., H, W, C), got shape {tuple(x.shape)}")
    if not jnp.issubdtype(x.dtype, jnp.floating):
        raise ValueError(f"perceptual.{fn}: {name} must be a float image in [0, 1], got dtype {x.dtype}")
    return x


def features(cfg: PerceptualConfig, params: Any, x: jax.Array) -> list[jax.Array]:
    """Feature maps ``F_l(x)`` (already channel-normalised where ``cfg`` says so) of NHWC ``x`` in [0, 1].

    ``x`` may have any leading dims; every map comes back as ``(B, h_l, w_l, c_l)`` with B their product.
    """
    x = _check_images(x, "x", "features")
    flat = x.reshape((-1,) + x.shape[-3:]).astype(jnp.float32)
    if cfg.kind == "filters":
        min_side = min(flat.shape[1], flat.shape[2])
        if min_side < 2 ** (cfg.levels - 1) * 3:
            raise ValueError(
                f"perceptual.features: images of {flat.shape[1]}x{flat.shape[2]} are too small for "
                f"levels={cfg.levels} (need side >= {3 * 2 ** (cfg.levels - 1)})"
            )
        return _filter_bank(flat, cfg.levels)
    if not params:
        raise ValueError(f"perceptual.features: kind={cfg.kind!r} needs feature params (init_params / train_feature_net)")
    maps = FeatureNet(cfg.channels).apply({"params": params}, flat)
    if cfg.normalize:
        maps = [f * jax.lax.rsqrt(jnp.sum(jnp.square(f), axis=-1, keepdims=True) + cfg.norm_eps) for f in maps]
    return maps


def distance(cfg: PerceptualConfig, params: Any, x: jax.Array, y: jax.Array) -> jax.Array:
    """Per-image perceptual distance ``Σ_l mean |F_l(x) − F_l(y)|``, shape ``x.shape[:-3]``.

    ``x`` and ``y``: float images in [0, 1] of identical shape ``(..., H, W, C)``. 0 when ``x == y``.
    """
    x = _check_images(x, "x", "distance")
    y = _check_images(y, "y", "distance")
    if x.shape != y.shape:
        raise ValueError(f"perceptual.distance: x and y must have the same shape, got {tuple(x.shape)} and {tuple(y.shape)}")
    if cfg.kind != "filters" and not params:
        raise ValueError(f"perceptual.distance: kind={cfg.kind!r} needs feature params (init_params / train_feature_net)")
    return _distance_impl(cfg, params, x, y)


@functools.partial(jax.jit, static_argnums=0)
def _distance_impl(cfg: PerceptualConfig, params: Any, x: jax.Array, y: jax.Array) -> jax.Array:
    lead = x.shape[:-3]
    # x and y go through the net as two separate calls of the same shape (not one concatenated batch),
    # so that identical images give bit-identical features and a distance of exactly 0.
    fx = features(cfg, params, x)
    fy = features(cfg, params, y)
    total = jnp.zeros((fx[0].shape[0],), jnp.float32)
    for a, b in zip(fx, fy):
        total = total + jnp.mean(jnp.abs(a - b), axis=(1, 2, 3))
    return total.reshape(lead)


def train_feature_net(
    cfg: PerceptualConfig,
    key: jax.Array,
    frames: jax.Array,
    *,
    steps: int = 2000,
    batch_size: int = 32,
    learning_rate: float = 1e-3,
    noise_std: float = 0.1,
    mask_prob: float = 0.25,
    patch: int = 8,
) -> tuple[Any, np.ndarray]:
    """Self-supervised pre-training of the ``'learned'`` feature net on the caller's frames.

    Objective (ours; masked denoising autoencoder in the spirit of Vincent et al. 2008 and He et al.
    2022): corrupt a frame with zero-mean uniform noise of std ``noise_std`` and by zeroing random
    ``patch``×``patch`` squares (probability ``mask_prob`` each), and reconstruct the clean frame (L1)
    from the deepest feature map alone. Only the feature net's parameters are returned; the decoder is
    thrown away.

    Args:
      cfg: a config with ``kind='learned'`` (its ``seed`` initialises the weights).
      key: PRNG key for batches and corruptions.
      frames: ``(N, H, W, C)`` uint8 frames or floats in [0, 1]; H and W divisible by
        ``2 ** len(cfg.channels)`` and by ``patch``.
      steps, batch_size, learning_rate: Adam pre-training schedule.

    Returns:
      ``(params, losses)``: the trained feature parameters and the ``(steps,)`` training losses.
    """
    if cfg.kind != "learned":
        raise ValueError(f"train_feature_net: cfg.kind must be 'learned', got {cfg.kind!r}")
    frames = jnp.asarray(frames)
    if frames.ndim != 4:
        raise ValueError(f"train_feature_net: frames must have shape (N, H, W, C), got shape {tuple(frames.shape)}")
    if frames.dtype == jnp.uint8:
        frames = frames.astype(jnp.float32) / 255.0
    elif not jnp.issubdtype(frames.dtype, jnp.floating):
        raise ValueError(f"train_feature_net: frames must be uint8 or float in [0, 1], got dtype {frames.dtype}")
    n, h, w, c = frames.shape
    div = 2 ** len(cfg.channels)
    if h % div or w % div or h % patch or w % patch:
        raise ValueError(
            f"train_feature_net: frame size {h}x{w} must be divisible by 2^{len(cfg.channels)}={div} and patch={patch}"
        )
    if steps < 1 or batch_size < 1:
        raise ValueError(f"train_feature_net: steps and batch_size must be >= 1, got {steps} and {batch_size}")

    net = FeatureNet(cfg.channels)
    head = _DenoiseHead(cfg.channels, c)
    k_head, key = jax.random.split(key)
    feat_params = init_params(cfg, (h, w, c))
    deepest = jax.eval_shape(lambda p, x: net.apply({"params": p}, x)[-1], feat_params, frames[:1])
    head_params = init_module(k_head, head, deepest)
    params = {"features": feat_params, "head": head_params}
    tx = optax.adam(learning_rate)
    opt_state = tx.init(params)

    gh, gw = h // patch, w // patch
    n_noise = batch_size * h * w * c
    n_mask = batch_size * gh * gw

    def loss_fn(p, clean, u_noise, u_mask):
        keep = (u_mask >= mask_prob).reshape(batch_size, gh, gw, 1)
        keep = jnp.repeat(jnp.repeat(keep, patch, axis=1), patch, axis=2)
        noise = (2.0 * u_noise.reshape(clean.shape) - 1.0) * (noise_std * np.sqrt(3.0))
        noisy = jnp.clip(clean + noise, 0.0, 1.0) * keep
        f = net.apply({"params": p["features"]}, noisy)[-1]
        recon = head.apply({"params": p["head"]}, f)
        return jnp.mean(jnp.abs(recon - (2.0 * clean - 1.0)))

    @jax.jit
    def run(p, o, k, data):
        def step(carry, k):
            p, o = carry
            # one uniform draw per step for batch indices, mask and noise: every separate jax.random
            # call costs XLA a threefry compile of its own
            u = jax.random.uniform(k, (batch_size + n_mask + n_noise,))
            idx = jnp.minimum((u[:batch_size] * n).astype(jnp.int32), n - 1)
            u_mask = u[batch_size : batch_size + n_mask]
            u_noise = u[batch_size + n_mask :]
            loss, g = jax.value_and_grad(loss_fn)(p, data[idx], u_noise, u_mask)
            upd, o = tx.update(g, o, p)
            return (optax.apply_updates(p, upd), o), loss

        return jax.lax.scan(step, (p, o), jax.random.split(k, steps))

    (params, _), losses = run(params, opt_state, key, frames)
    return params["features"], np.asarray(losses)
