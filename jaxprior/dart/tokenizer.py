"""DART's image tokenizer: a VQ-VAE from 64×64×3 frames to K = 16 discrete tokens (thesis §3.3.1).

Thesis, §3.3.1 and Eq. 3.1: a CNN encoder f_θ maps the frame x_t to continuous latents ẑ_t^k, the
quantiser q (Eq. 3.1, ``ẑ_q = q(ẑ_t^k; φ_q, Z)``) replaces every latent by its nearest codeword of a
codebook Z of N codes, and a decoder g_ϕ maps the codes back to a frame x̂_t. The loss is "a weighted
sum" of a reconstruction loss, the codebook and commitment losses of van den Oord et al. (2017), and a
perceptual loss (Esser, Rombach & Ommer 2021)::

    L = w_rec · ℓ_rec(x, x̂) + w_cb · ||sg(z) − e||² + β · ||z − sg(e)||² + w_perc · d_perc(x, x̂)

Architecture (Table 3.6; the thesis gives no more detail, the rest follows IRIS, Micheli et al. 2023,
whose tokenizer DART reuses, itself the VQGAN encoder/decoder of Esser et al. 2021):

* Encoder: 3×3 conv to ``base_channels``; for each of ``len(channel_mult)`` levels
  ``num_res_blocks`` residual blocks (GroupNorm → swish → 3×3 conv, twice, with a 1×1 skip when the
  width changes), each followed by a single-head self-attention block when the level's resolution is
  in ``attn_resolutions``; a stride-2 3×3 conv between levels (``num_down`` = 4 of them, 64 → 4, so a
  4×4 grid of K = 16 tokens); a middle res → attention → res; GroupNorm → swish → 3×3 conv to ``d``.
* Decoder: the mirror image (3×3 conv from ``d``, middle block, ``num_res_blocks + 1`` residual
  blocks per level as in VQGAN/IRIS, nearest-neighbour 2× upsampling + 3×3 conv between levels),
  GroupNorm → swish → 3×3 conv to 3 channels.

How Table 3.6 is read:

* "Encoder/Decoder convolutional layers 4": four resolution changes (down- resp. up-samplings), the
  only reading that gives "Tokens per image K = 16" from 64×64 (64 / 2⁴ = 4, 4×4 = 16); IRIS writes it
  as ``ch_mult = [1, 1, 1, 1, 1]`` (five levels, four downsamplings).
* "Per layer residual blocks 2": ``num_res_blocks = 2`` per level (IRIS' value).
* "Self-attention layers 8 / 16": attention blocks at feature resolutions 8×8 and 16×16, IRIS'
  ``attn_resolutions = [8, 16]`` (plus the middle-block attention at 4×4 that VQGAN always has).
* Codebook size N = 512, embedding dimension d = 512, swish, lr 1e-4, batch 64: as printed.
* ``base_channels = 64`` is IRIS' ``ch``; the thesis does not give it.

Deviations from IRIS, and why:

* IRIS has a 1×1 ``pre_quant_conv``/``post_quant_conv`` between a 512-channel latent and the 512-d
  codebook; with both widths equal we fold them into the last/first 3×3 conv (fewer parameters, same
  function class).
* The latent losses are per-element means (vq's squared-norm-per-vector losses divided by ``d``), the
  scale IRIS uses, so ``β`` and the other weights act on comparable magnitudes. IRIS uses β = 1 and
  L1 reconstruction; we default to β = 0.25 of van den Oord et al. (2017), as the task asks.
* The perceptual term is not VGG-LPIPS (no pretrained network can be downloaded): see
  :mod:`jaxprior.dart.perceptual` for the offline feature networks and the default.
* The codebook is trained by gradient (IRIS, and the codebook loss the thesis names) by default; the
  EMA update of :func:`jaxprior.core.vq.ema_update` is available with ``codebook_update='ema'``.

Frames enter as uint8 ``(..., 64, 64, 3)`` (or floats in [0, 1]); internally the network works on
``2x − 1`` in [−1, 1] (IRIS' preprocessing) and reconstruction losses are measured on that scale.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Literal, Optional

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from jaxprior.core import config as cfglib
from jaxprior.core.config import field
from jaxprior.core import vq
from jaxprior.dart import perceptual as perc

__all__ = [
    "TokenizerConfig",
    "TokenizerState",
    "TokenizerTrainState",
    "Encoder",
    "Decoder",
    "Tokenizer",
    "init",
    "param_count",
]

_ACTIVATIONS = {"swish": nn.swish, "relu": nn.relu, "gelu": nn.gelu}


@dataclasses.dataclass(frozen=True)
class TokenizerConfig:
    """VQ-VAE tokenizer hyper-parameters; defaults are the paper values (Table 3.6 + IRIS). The CPU size of the
    presets and tests is :func:`experiments.dart.tokenizer_tiny`."""

    image_size: int = field(64, doc="Input frame side H = W (Table 3.6: 64x64).", low=1)
    channels: int = field(3, doc="Image channels (Table 3.6: 3, RGB).", low=1)
    base_channels: int = field(64, doc="Width of the first conv level (IRIS ch=64; not in the thesis).", low=1)
    channel_mult: tuple[int, ...] = field(
        (1, 1, 1, 1, 1), doc="Width multiplier of each resolution level; length num_down + 1 (IRIS ch_mult).", low=1
    )
    num_down: int = field(
        4, doc="Down-/up-samplings (Table 3.6 'conv layers 4'): grid = image_size / 2^num_down = 4.", low=0
    )
    num_res_blocks: int = field(2, doc="Residual blocks per encoder level (Table 3.6: 2); decoder uses +1.", low=1)
    attn_resolutions: tuple[int, ...] = field(
        (8, 16), doc="Feature resolutions with self-attention after each res block (Table 3.6 '8 / 16').", low=1
    )
    norm_groups: int = field(32, doc="GroupNorm groups (capped by gcd with the width).", low=1)
    activation: Literal["swish", "relu", "gelu"] = field("swish", doc="Nonlinearity (Table 3.6: Swish).")
    dropout: float = field(0.0, doc="Dropout inside residual blocks (IRIS: 0.0).", low=0.0, high=0.99)
    codebook_size: int = field(512, doc="Number of codes N (Table 3.6: 512).", low=1)
    embed_dim: int = field(512, doc="Code / latent dimension d (Table 3.6: 512).", low=1)
    codebook_init_scale: Optional[float] = field(
        None, doc="Std of the initial codes; None = 1/N (IRIS draws U(-1/N, 1/N)).", low=0.0
    )
    codebook_update: Literal["gradient", "ema"] = field(
        "gradient", doc="Train codes by the codebook loss with Adam (IRIS) or by EMA (vq.ema_update)."
    )
    ema_decay: float = field(0.99, doc="EMA decay when codebook_update='ema'.", low=0.0, high=0.9999)
    reconstruction: Literal["l1", "l2"] = field("l1", doc="Reconstruction loss on [-1, 1] pixels (IRIS: L1).")
    reconstruction_weight: float = field(1.0, doc="Weight of the reconstruction loss.", low=0.0)
    codebook_weight: float = field(1.0, doc="Weight of the codebook loss ||sg(z) - e||^2 (gradient mode).", low=0.0)
    commitment_weight: float = field(0.25, doc="beta of the commitment loss ||z - sg(e)||^2 (van den Oord 2017).", low=0.0)
    perceptual_weight: float = field(1.0, doc="Weight of the perceptual loss; 0 disables it (not computed).", low=0.0)
    perceptual: perc.PerceptualConfig = field(
        factory=perc.PerceptualConfig, doc="Feature net of the perceptual loss (not VGG-LPIPS; see perceptual.py)."
    )
    learning_rate: float = field(1e-4, doc="Adam learning rate (Table 3.6: 0.0001).", low=0.0)
    grad_clip: float = field(10.0, doc="Global-norm gradient clip (IRIS: 10).", low=0.0)
    batch_size: int = field(64, doc="Frames per training batch (Table 3.6: 64); sampled by the caller.", low=1)
    dtype: Literal["float32", "bfloat16"] = field(
        "float32", doc="Compute dtype of the encoder and decoder convolutions, norms and attention (params stay "
        "float32; latents, quantisation and losses are float32).")

    def __post_init__(self):
        cfglib.validate(self)
        if len(self.channel_mult) != self.num_down + 1:
            raise cfglib.ConfigError(
                f"TokenizerConfig: channel_mult needs num_down + 1 = {self.num_down + 1} entries, "
                f"got {len(self.channel_mult)}: {self.channel_mult}"
            )
        if self.image_size % (2**self.num_down):
            raise cfglib.ConfigError(
                f"TokenizerConfig: image_size={self.image_size} must be divisible by 2^num_down={2 ** self.num_down}"
            )

    @property
    def grid(self) -> int:
        """Side of the token grid: ``image_size / 2^num_down``."""
        return self.image_size // (2**self.num_down)

    @property
    def tokens_per_frame(self) -> int:
        """K = grid² (Table 3.6: 16)."""
        return self.grid * self.grid

    @property
    def frame_shape(self) -> tuple[int, int, int]:
        return (self.image_size, self.image_size, self.channels)


# ----------------------------------------------------------------------------------------------
# networks


def _norm(groups: int, width: int, dtype=jnp.float32, activation: str | None = None) -> "GroupNorm":
    # flax computes the group statistics in float32 whatever the compute dtype
    return GroupNorm(groups=math.gcd(groups, width), dtype=dtype, activation=activation)


class GroupNorm(nn.Module):
    """Flax's ``nn.GroupNorm`` (epsilon 1e-6), optionally followed by the activation, under ``jax.checkpoint``.

    The same parameters under the same names (``GroupNorm_<i>/scale``, ``bias``) and the same forward values
    as ``nn.GroupNorm`` then the activation; what changes is what the backward pass keeps. Without the
    checkpoint, autodiff stores the centred input, the normalised input and the activation's sigmoid of every
    norm, each a full activation tensor (at the paper size 256 x 64 x 64 x 64 float32 = 268 MB); with it only
    the norm's input is kept and the cheap element-wise chain is recomputed in the backward pass (issue #38.1:
    the tokenizer step's bytes accessed, ``benchmarks/dart_costs.py``)."""

    groups: int
    dtype: Any = jnp.float32
    activation: Optional[str] = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        c = x.shape[-1]
        scale = self.param("scale", nn.initializers.ones, (c,), jnp.float32)
        bias = self.param("bias", nn.initializers.zeros, (c,), jnp.float32)
        norm = nn.GroupNorm(num_groups=self.groups, epsilon=1e-6, dtype=self.dtype, parent=None)
        act = _ACTIVATIONS[self.activation] if self.activation else None

        def f(x, scale, bias):
            y = norm.apply({"params": {"scale": scale, "bias": bias}}, x)
            return act(y) if act is not None else y

        return jax.checkpoint(f)(x, scale, bias)


def _conv(features: int, kernel, dtype, **kw) -> nn.Conv:
    return nn.Conv(features, kernel, dtype=dtype, param_dtype=jnp.float32, **kw)


class ResBlock(nn.Module):
    """Pre-activation residual block: (GN → act → 3×3 conv) ×2, 1×1 skip projection if widths differ."""

    width: int
    groups: int
    activation: str
    dropout: float
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, train: bool) -> jax.Array:
        dt = self.dtype
        h = _conv(self.width, (3, 3), dt, padding="SAME", name="conv1")(_norm(self.groups, x.shape[-1], dt, self.activation)(x))
        h = _norm(self.groups, self.width, dt, self.activation)(h)
        h = nn.Dropout(self.dropout, deterministic=not train)(h)
        h = _conv(self.width, (3, 3), dt, padding="SAME", name="conv2")(h)
        if x.shape[-1] != self.width:
            x = _conv(self.width, (1, 1), dt, name="skip")(x)
        return x + h


class AttnBlock(nn.Module):
    """Single-head spatial self-attention with a residual connection (VQGAN's ``AttnBlock``)."""

    groups: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        b, h, w, c = x.shape
        dt = self.dtype
        dense = functools.partial(nn.Dense, c, dtype=dt, param_dtype=jnp.float32)
        y = _norm(self.groups, c, dt)(x).reshape(b, h * w, c)
        q, k, v = dense(name="q")(y), dense(name="k")(y), dense(name="v")(y)
        logits = jnp.einsum("bqc,bkc->bqk", q, k, preferred_element_type=jnp.float32) / math.sqrt(c)
        att = jax.nn.softmax(logits, axis=-1).astype(dt)  # softmax in float32
        o = dense(name="proj")(jnp.einsum("bqk,bkc->bqc", att, v))
        return x + o.reshape(b, h, w, c)


class Encoder(nn.Module):
    """f_θ: ``(B, H, W, C)`` in [−1, 1] → ``(B, g, g, d)`` continuous latents ẑ (thesis §3.3.1)."""

    cfg: TokenizerConfig

    @nn.compact
    def __call__(self, x: jax.Array, train: bool = False) -> jax.Array:
        cfg = self.cfg
        dt = jnp.dtype(cfg.dtype)
        res = cfg.image_size
        h = _conv(cfg.base_channels, (3, 3), dt, padding="SAME", name="conv_in")(x)
        for level, mult in enumerate(cfg.channel_mult):
            width = cfg.base_channels * mult
            for i in range(cfg.num_res_blocks):
                h = ResBlock(width, cfg.norm_groups, cfg.activation, cfg.dropout, dt, name=f"down{level}_res{i}")(h, train)
                if res in cfg.attn_resolutions:
                    h = AttnBlock(cfg.norm_groups, dt, name=f"down{level}_attn{i}")(h)
            if level < cfg.num_down:
                h = _conv(width, (3, 3), dt, strides=(2, 2), padding="SAME", name=f"down{level}_sample")(h)
                res //= 2
        width = h.shape[-1]
        h = ResBlock(width, cfg.norm_groups, cfg.activation, cfg.dropout, dt, name="mid_res0")(h, train)
        h = AttnBlock(cfg.norm_groups, dt, name="mid_attn")(h)
        h = ResBlock(width, cfg.norm_groups, cfg.activation, cfg.dropout, dt, name="mid_res1")(h, train)
        h = _norm(cfg.norm_groups, width, dt, cfg.activation)(h)
        return _conv(cfg.embed_dim, (3, 3), dt, padding="SAME", name="conv_out")(h).astype(jnp.float32)


class Decoder(nn.Module):
    """g_ϕ: ``(B, g, g, d)`` quantised latents → ``(B, H, W, C)`` frames on the [−1, 1] scale (unclipped)."""

    cfg: TokenizerConfig

    @nn.compact
    def __call__(self, z: jax.Array, train: bool = False) -> jax.Array:
        cfg = self.cfg
        dt = jnp.dtype(cfg.dtype)
        res = cfg.grid
        width = cfg.base_channels * cfg.channel_mult[-1]
        h = _conv(width, (3, 3), dt, padding="SAME", name="conv_in")(z)
        h = ResBlock(width, cfg.norm_groups, cfg.activation, cfg.dropout, dt, name="mid_res0")(h, train)
        h = AttnBlock(cfg.norm_groups, dt, name="mid_attn")(h)
        h = ResBlock(width, cfg.norm_groups, cfg.activation, cfg.dropout, dt, name="mid_res1")(h, train)
        for level in reversed(range(len(cfg.channel_mult))):
            width = cfg.base_channels * cfg.channel_mult[level]
            for i in range(cfg.num_res_blocks + 1):
                h = ResBlock(width, cfg.norm_groups, cfg.activation, cfg.dropout, dt, name=f"up{level}_res{i}")(h, train)
                if res in cfg.attn_resolutions:
                    h = AttnBlock(cfg.norm_groups, dt, name=f"up{level}_attn{i}")(h)
            if level > 0:
                h = jnp.repeat(jnp.repeat(h, 2, axis=1), 2, axis=2)  # nearest-neighbour 2x
                h = _conv(width, (3, 3), dt, padding="SAME", name=f"up{level}_sample")(h)
                res *= 2
        h = _norm(cfg.norm_groups, h.shape[-1], dt, cfg.activation)(h)
        return _conv(cfg.channels, (3, 3), dt, padding="SAME", name="conv_out")(h).astype(jnp.float32)


# ----------------------------------------------------------------------------------------------
# state


@struct.dataclass
class TokenizerState:
    """Tokenizer weights: ``params = {'encoder': ..., 'decoder': ...}`` and the VQ codebook Z."""

    params: Any
    codebook: vq.Codebook


@struct.dataclass
class TokenizerTrainState:
    """Weights plus Adam state; ``opt_state`` covers ``{'params', 'codes'}`` (codes only in gradient mode)."""

    params: Any
    codebook: vq.Codebook
    opt_state: Any
    step: jax.Array


def param_count(tree: Any) -> int:
    """Number of scalars in a pytree of arrays."""
    return int(sum(np.prod(np.shape(x)) for x in jax.tree.leaves(tree)))


# ----------------------------------------------------------------------------------------------
# tokenizer


class Tokenizer:
    """Pure functions of the VQ-VAE tokenizer for one :class:`TokenizerConfig`.

    Every method takes and returns arrays / pytrees only and can be used inside ``jit``/``vmap``/
    ``grad``; called eagerly they check shapes and dtypes first (values too, where known) and then
    run a jit-compiled core. ``perceptual_params`` are the feature-net weights of the perceptual loss
    (``'filters'``: none; ``'random'``: drawn from the config seed when omitted; ``'learned'``: required,
    from :func:`jaxprior.dart.perceptual.train_feature_net`).
    """

    def __init__(self, cfg: TokenizerConfig, perceptual_params: Any = None):
        if not isinstance(cfg, TokenizerConfig):
            raise TypeError(f"Tokenizer: cfg must be a TokenizerConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.decoder = Decoder(cfg)
        pc = cfg.perceptual
        if cfg.perceptual_weight > 0 and pc.kind == "learned" and perceptual_params is None:
            raise ValueError(
                "Tokenizer: perceptual.kind='learned' needs perceptual_params from "
                "jaxprior.dart.perceptual.train_feature_net (or set perceptual_weight=0)"
            )
        if perceptual_params is None:
            perceptual_params = perc.init_params(pc, cfg.frame_shape) if pc.kind == "random" else {}
        self.perceptual_params = perceptual_params
        self.optimizer = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.learning_rate))
        self._encode = jax.jit(self.encode_inline)
        self._encode_latents = jax.jit(lambda p, x: self._latents(p, x, False, None))
        self._decode = jax.jit(self._decode_impl)
        self._decode_latents = jax.jit(lambda p, z: jnp.clip((self._decode_raw(p, z, False, None) + 1.0) / 2.0, 0.0, 1.0))
        self._loss = jax.jit(self._loss_impl)
        self._train_step = jax.jit(self.train_step_inline)

    # -- input checks -------------------------------------------------------------------------

    def _frames_to_unit(self, frames: Any, fn: str) -> jax.Array:
        frames = jnp.asarray(frames)
        want = self.cfg.frame_shape
        if frames.ndim < 3 or tuple(frames.shape[-3:]) != want:
            raise ValueError(
                f"Tokenizer.{fn}: frames must have shape (..., {want[0]}, {want[1]}, {want[2]}), "
                f"got shape {tuple(frames.shape)}"
            )
        if frames.dtype == jnp.uint8:
            return frames.astype(jnp.float32) / 255.0
        if jnp.issubdtype(frames.dtype, jnp.floating):
            concrete = _concrete(frames)
            if concrete is not None and concrete.size and (concrete.min() < 0.0 or concrete.max() > 1.0):
                raise ValueError(
                    f"Tokenizer.{fn}: float frames must lie in [0, 1], got range [{concrete.min()}, {concrete.max()}]"
                )
            return frames.astype(jnp.float32)
        raise ValueError(f"Tokenizer.{fn}: frames must be uint8 (0..255) or float in [0, 1], got dtype {frames.dtype}")

    def _check_tokens(self, codebook: vq.Codebook, tokens: Any, fn: str) -> jax.Array:
        tokens = jnp.asarray(tokens)
        k = self.cfg.tokens_per_frame
        if tokens.ndim < 1 or tokens.shape[-1] != k:
            raise ValueError(f"Tokenizer.{fn}: tokens must have shape (..., {k}), got shape {tuple(tokens.shape)}")
        if not jnp.issubdtype(tokens.dtype, jnp.integer):
            raise ValueError(f"Tokenizer.{fn}: tokens must be integer ids, got dtype {tokens.dtype}")
        concrete = _concrete(tokens)
        if concrete is not None and concrete.size and (concrete.min() < 0 or concrete.max() >= codebook.capacity):
            raise ValueError(
                f"Tokenizer.{fn}: token ids must lie in [0, {codebook.capacity}), got range "
                f"[{concrete.min()}, {concrete.max()}]"
            )
        return tokens

    def _check_codebook(self, codebook: vq.Codebook, fn: str) -> None:
        want = (self.cfg.codebook_size, self.cfg.embed_dim)
        if tuple(codebook.codes.shape) != want:
            raise ValueError(f"Tokenizer.{fn}: codebook.codes must have shape {want}, got {tuple(codebook.codes.shape)}")

    # -- construction -------------------------------------------------------------------------

    def init(self, key: jax.Array) -> TokenizerState:
        """Fresh encoder/decoder weights and a single-slice euclidean codebook of N codes (Table 3.6)."""
        return init(key, self.cfg)

    def init_train(self, key: jax.Array) -> TokenizerTrainState:
        """:meth:`init` plus Adam state over the weights (and the codes in gradient mode), step 0."""
        st = self.init(key)
        return TokenizerTrainState(
            params=st.params,
            codebook=st.codebook,
            opt_state=self.optimizer.init(self._trainable(st.params, st.codebook)),
            step=jnp.zeros((), jnp.int32),
        )

    def _trainable(self, params: Any, codebook: vq.Codebook) -> dict:
        if self.cfg.codebook_update == "gradient":
            return {"params": params, "codes": codebook.codes}
        return {"params": params}

    # -- inference ------------------------------------------------------------------------------

    def encode_latents(self, params: Any, frames: Any, *, train: bool = False, key: jax.Array | None = None) -> jax.Array:
        """Continuous encoder output ẑ ``(..., g, g, d)`` of frames ``(..., H, W, C)`` (uint8 or [0, 1])."""
        x = self._frames_to_unit(frames, "encode_latents")
        if train and key is not None:
            return self._latents(params, x, True, key)
        return self._encode_latents(params, x)

    def _latents(self, params, x01, train, key):
        lead = x01.shape[:-3]
        flat = (2.0 * x01 - 1.0).reshape((-1,) + x01.shape[-3:])
        rngs = {"dropout": key} if (train and key is not None) else None
        z = self.encoder.apply({"params": params["encoder"]}, flat, train=train and key is not None, rngs=rngs)
        return z.reshape(lead + z.shape[1:])

    def encode(self, params: Any, codebook: vq.Codebook, frames: Any) -> jax.Array:
        """Token ids ``(..., K)`` int32 (row-major over the g×g grid) of frames ``(..., H, W, C)``."""
        self._check_codebook(codebook, "encode")
        x = self._frames_to_unit(frames, "encode")
        return self._encode(params, codebook, x)

    def encode_inline(self, params: Any, codebook: vq.Codebook, x01: jax.Array) -> jax.Array:
        """:meth:`encode` without its input checks and its own jit, for use inside an outer jit: token ids
        ``(..., K)`` of float frames ``x01`` ``(..., H, W, C)`` already scaled to [0, 1]."""
        z = self._latents(params, x01, False, None)
        idx = vq.quantize(codebook, z).indices
        return idx.reshape(idx.shape[:-2] + (self.cfg.tokens_per_frame,))

    def embed_tokens(self, codebook: vq.Codebook, tokens: Any) -> jax.Array:
        """Code vectors of token ids ``(..., K)`` as the latent grid ``(..., g, g, d)``."""
        self._check_codebook(codebook, "embed_tokens")
        tokens = self._check_tokens(codebook, tokens, "embed_tokens")
        return self._embed(codebook, tokens)

    def _embed(self, codebook, tokens):
        g = self.cfg.grid
        e = jnp.take(codebook.codes, tokens, axis=0)
        return e.reshape(tokens.shape[:-1] + (g, g, self.cfg.embed_dim))

    def decode_latents(self, params: Any, z_q: jax.Array) -> jax.Array:
        """Decoder output ``(..., H, W, C)`` for latent grids ``(..., g, g, d)``, mapped to and clipped in [0, 1]."""
        z_q = jnp.asarray(z_q)
        g, d = self.cfg.grid, self.cfg.embed_dim
        if z_q.ndim < 3 or tuple(z_q.shape[-3:]) != (g, g, d):
            raise ValueError(f"Tokenizer.decode_latents: z_q must have shape (..., {g}, {g}, {d}), got {tuple(z_q.shape)}")
        return self._decode_latents(params, z_q)

    def _decode_raw(self, params, z_q, train, key):
        lead = z_q.shape[:-3]
        flat = z_q.reshape((-1,) + z_q.shape[-3:])
        rngs = {"dropout": key} if (train and key is not None) else None
        x = self.decoder.apply({"params": params["decoder"]}, flat, train=train and key is not None, rngs=rngs)
        return x.reshape(lead + x.shape[1:])

    def decode(self, params: Any, codebook: vq.Codebook, tokens: Any) -> jax.Array:
        """Frames ``(..., H, W, C)`` float32 in [0, 1] from token ids ``(..., K)``."""
        self._check_codebook(codebook, "decode")
        tokens = self._check_tokens(codebook, tokens, "decode")
        return self._decode(params, codebook, tokens)

    def _decode_impl(self, params, codebook, tokens):
        x = self._decode_raw(params, self._embed(codebook, tokens), False, None)
        return jnp.clip((x + 1.0) / 2.0, 0.0, 1.0)

    def reconstruct(self, params: Any, codebook: vq.Codebook, frames: Any) -> jax.Array:
        """``decode(encode(frames))``: frames in [0, 1]."""
        return self.decode(params, codebook, self.encode(params, codebook, frames))

    # -- training ---------------------------------------------------------------------------------

    def loss(self, params: Any, codebook: vq.Codebook, frames: Any, key: jax.Array) -> tuple[jax.Array, dict]:
        """Total VQ-VAE loss (module docstring) of a batch ``(..., H, W, C)`` and its terms.

        ``key`` drives dropout (unused when ``cfg.dropout == 0``). Metrics: ``total``,
        ``reconstruction``, ``codebook``, ``commitment``, ``perceptual`` (0 when disabled), ``perplexity``
        and ``codes_used`` (distinct codes in the batch).
        """
        self._check_codebook(codebook, "loss")
        x = self._frames_to_unit(frames, "loss")
        total, (metrics, _, _) = self._loss(params, codebook, x, key)
        return total, metrics

    def _loss_impl(self, params, codebook, x01, key):
        cfg = self.cfg
        x01 = x01.reshape((-1,) + x01.shape[-3:])
        # split only when dropout needs randomness: every jax.random op costs a threefry compile
        k_enc, k_dec = jax.random.split(key) if cfg.dropout > 0 else (None, None)
        z = self._latents(params, x01, True, k_enc)
        q = vq.quantize(codebook, z)
        x_hat = self._decode_raw(params, q.z_q, True, k_dec)
        target = 2.0 * x01 - 1.0
        err = x_hat - target
        rec = jnp.mean(jnp.abs(err)) if cfg.reconstruction == "l1" else jnp.mean(jnp.square(err))
        cb_loss = q.codebook_loss / cfg.embed_dim
        commit = q.commitment_loss / cfg.embed_dim
        if cfg.perceptual_weight > 0:
            p_loss = jnp.mean(perc.distance(cfg.perceptual, self.perceptual_params, x01, (x_hat + 1.0) / 2.0))
        else:
            p_loss = jnp.zeros((), jnp.float32)
        total = cfg.reconstruction_weight * rec + cfg.commitment_weight * commit + cfg.perceptual_weight * p_loss
        if cfg.codebook_update == "gradient":
            total = total + cfg.codebook_weight * cb_loss
        used = jnp.sum(jnp.any(q.encodings.reshape(-1, codebook.capacity) > 0, axis=0))
        metrics = {
            "total": total,
            "reconstruction": rec,
            "codebook": cb_loss,
            "commitment": commit,
            "perceptual": p_loss,
            "perplexity": q.perplexity,
            "codes_used": used.astype(jnp.int32),
        }
        return total, (metrics, z, q.indices)

    def train_step(self, state: TokenizerTrainState, frames: Any, key: jax.Array) -> tuple[TokenizerTrainState, dict]:
        """One Adam step (global-norm clip ``cfg.grad_clip``) on a batch of frames; EMA codebook update
        afterwards when ``codebook_update='ema'``. Returns the new state and the loss metrics plus
        the gradient norms (before clipping) ``grad_norm``, ``grad_norm_encoder``, ``grad_norm_decoder``."""
        self._check_codebook(state.codebook, "train_step")
        x = self._frames_to_unit(frames, "train_step")
        return self._train_step(state, x, key)

    def train_step_inline(self, state: TokenizerTrainState, x01: jax.Array, key: jax.Array
                          ) -> tuple[TokenizerTrainState, dict]:
        """:meth:`train_step` without its input checks and its own jit, for use inside an outer jit (e.g. one
        compiled function that samples the batch from a replay and updates): frames ``x01`` already in [0, 1]."""

        def objective(trainable):
            cb = state.codebook
            if "codes" in trainable:
                cb = cb.replace(codes=trainable["codes"])
            total, aux = self._loss_impl(trainable["params"], cb, x01, key)
            return total, aux

        trainable = self._trainable(state.params, state.codebook)
        (_, (metrics, z, idx)), grads = jax.value_and_grad(objective, has_aux=True)(trainable)
        updates, opt_state = self.optimizer.update(grads, state.opt_state, trainable)
        new = optax.apply_updates(trainable, updates)
        codebook = state.codebook
        if "codes" in new:
            codebook = codebook.replace(codes=new["codes"])
        else:
            codebook = vq.ema_update(codebook, z, idx)
        def norm(tree):
            return jnp.sqrt(sum(jnp.sum(jnp.square(g)) for g in jax.tree.leaves(tree)))

        metrics = dict(
            metrics,
            grad_norm=norm(grads),
            grad_norm_encoder=norm(grads["params"]["encoder"]),
            grad_norm_decoder=norm(grads["params"]["decoder"]),
        )
        return (
            TokenizerTrainState(params=new["params"], codebook=codebook, opt_state=opt_state, step=state.step + 1),
            metrics,
        )

    # -- accounting -------------------------------------------------------------------------------

    def flops_per_frame(self, params: Any, codebook: vq.Codebook) -> dict[str, float]:
        """XLA cost-analysis FLOPs of encode and of decode for one frame (compiled for batch 1)."""
        x = jnp.zeros((1, *self.cfg.frame_shape), jnp.float32)
        t = jnp.zeros((1, self.cfg.tokens_per_frame), jnp.int32)
        out = {}
        for name, fn, arg in (("encode", self.encode_inline, x), ("decode", self._decode_impl, t)):
            cost = jax.jit(fn).lower(params, codebook, arg).compile().cost_analysis()
            if isinstance(cost, (list, tuple)):
                cost = cost[0]
            out[name] = float(cost.get("flops", float("nan")))
        return out


def init(key: jax.Array, cfg: TokenizerConfig) -> TokenizerState:
    """Fresh weights ``{'encoder', 'decoder'}`` and the codebook (no optimizer; same as ``Tokenizer(cfg).init``).

    The codebook is one euclidean slice of N codes drawn as ``codebook_init_scale · N(0, I)``.
    """
    if not isinstance(cfg, TokenizerConfig):
        raise TypeError(f"tokenizer.init: cfg must be a TokenizerConfig, got {type(cfg).__name__}")
    k_enc, k_dec, k_cb = jax.random.split(key, 3)
    params = _init_networks(k_enc, k_dec, cfg)
    scale = cfg.codebook_init_scale if cfg.codebook_init_scale is not None else 1.0 / cfg.codebook_size
    codebook = vq.init(
        k_cb,
        cfg.codebook_size,
        cfg.embed_dim,
        metric="euclidean",
        decay=cfg.ema_decay,
        initial_slice_size=cfg.codebook_size,
        init_scale=scale,
    )
    return TokenizerState(params=params, codebook=codebook)


def _init_networks(k_enc: jax.Array, k_dec: jax.Array, cfg: TokenizerConfig) -> dict:
    """Encoder and decoder weights by :func:`jaxprior.dart.perceptual.init_module` (LeCun-normal
    kernels, zero biases, unit GroupNorm scales; one normal draw per network instead of Flax's
    per-layer initialisers, whose threefry compiles take tens of seconds on CPU for this net)."""
    x = jax.ShapeDtypeStruct((1, *cfg.frame_shape), jnp.float32)
    z = jax.ShapeDtypeStruct((1, cfg.grid, cfg.grid, cfg.embed_dim), jnp.float32)
    return {"encoder": perc.init_module(k_enc, Encoder(cfg), x), "decoder": perc.init_module(k_dec, Decoder(cfg), z)}


def _concrete(x: Any) -> np.ndarray | None:
    """``x`` as a NumPy array when its value is known now, ``None`` inside a trace."""
    try:
        return np.asarray(x)
    except jax.errors.JAXTypeError:
        return None
