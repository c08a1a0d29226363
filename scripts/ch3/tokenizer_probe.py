"""Which CPU-sized tokenizer keeps Boxing's boxers? (issue #13: a CPU tokenizer preset that keeps the moving objects)

docs/results/ch3_cpu20.md (section 5) found the cpu preset's tiny VQ-VAE mapping Boxing's ~3,000 distinct frames to
1-95 token frames: the boxers are lost, so nothing downstream can learn. This probe trains candidate tokenizer
configurations on the same kind of data, a uniform-random policy's Boxing frames (the training protocol of
``jaxprior.envs.atari``: frame skip 4, max-pooled, 64x64), and measures on held-out frames of another seed:

* ``distinct_token_frames``: distinct K-token frames among the held-out frames (all distinct in pixels);
* ``token_change_steps``: the fraction of consecutive held-out steps whose tokens differ;
* ``fg_err_ratio``: the reconstruction's mean absolute error on the *moving* pixels (those that differ from the
  per-pixel median frame of the training set by > 0.1) divided by the error of the median frame itself there;
  1.0 means the reconstruction is no better than drawing the static background, 0 is perfect;
* ``bg_err``: the mean absolute error on the other pixels.

Every configuration trains for the same number of Adam steps and batch (``--steps``, ``--batch``), with the
tokenizer's own loss (L1 + codebook + commitment + perceptual, as the preset sets it). Time per step is the
2-core CPU's. Usage (about 30 min for the default list on 2 idle cores)::

    python -m scripts.ch3.tokenizer_probe --out docs/results/ch3_tokenizer_probe_20261217.json
"""
from __future__ import annotations

import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.dart import tokenizer_tiny
from jaxprior.core.commands import ArgumentParser
from jaxprior.dart.tokenizer import Tokenizer
from jaxprior.envs.atari import AtariBatch, AtariConfig

#: name -> overrides of experiments.dart.tokenizer_tiny (the cpu preset's tokenizer is "tiny")
CANDIDATES = {
    "tiny": {},
    "tiny_no_perceptual": {"perceptual_weight": 0.0},
    "tiny_N128_d32": {"codebook_size": 128, "embed_dim": 32},
    "wide16_N128_d32": {"base_channels": 16, "codebook_size": 128, "embed_dim": 32},
    "tiny_lr3e-3": {"learning_rate": 3e-3},
    "grid8_N128_d32": {"num_down": 3, "channel_mult": (1, 1, 1, 1), "attn_resolutions": (), "codebook_size": 128,
                       "embed_dim": 32},
}


def frames(seed: int, n: int) -> np.ndarray:
    """``n`` consecutive training-protocol observations of Boxing under a uniform-random policy."""
    batch = AtariBatch(AtariConfig(game="Boxing", num_envs=1, seed=seed))
    rng = np.random.default_rng(seed)
    out = [batch.reset(seed=seed)[0]]
    for _ in range(n - 1):
        obs, *_ = batch.step(rng.integers(0, batch.num_actions, size=(1,)))
        out.append(obs[0])
    return np.stack(out)


def probe(name: str, overrides: dict, train: np.ndarray, test: np.ndarray, steps: int, batch: int, seed: int) -> dict:
    cfg = tokenizer_tiny(batch_size=batch, **overrides)
    tok = Tokenizer(cfg)
    state = jax.jit(tok.init_train)(jax.random.PRNGKey(seed))
    data = jnp.asarray(train)

    @jax.jit
    def step(state, key):
        k_idx, k_loss = jax.random.split(key)
        idx = jax.random.randint(k_idx, (batch,), 0, data.shape[0])
        return tok.train_step_inline(state, data[idx].astype(jnp.float32) / 255.0, k_loss)

    key = jax.random.PRNGKey(seed + 1)
    state, m = step(state, key)  # compile
    jax.block_until_ready(m)
    t0 = time.time()
    for i in range(steps - 1):
        key, k = jax.random.split(key)
        state, m = step(state, k)
    jax.block_until_ready(m)
    sec_per_step = (time.time() - t0) / max(steps - 1, 1)

    encode = jax.jit(lambda f: tok.encode(state.params, state.codebook, f))
    recon = jax.jit(lambda f: tok.reconstruct(state.params, state.codebook, f))
    toks = np.concatenate([np.asarray(encode(jnp.asarray(test[i:i + 100]))) for i in range(0, len(test), 100)])
    rec = np.concatenate([np.asarray(recon(jnp.asarray(test[i:i + 100]))) for i in range(0, len(test), 100)])
    rec = rec.astype(np.float32)
    x = test.astype(np.float32) / 255.0
    median = np.median(train.astype(np.float32) / 255.0, axis=0)
    moving = np.abs(x - median[None]).max(-1) > 0.1  # (T, H, W): pixels off the static background
    err = np.abs(rec - x).mean(-1)
    bg_err_median = np.abs(median[None] - x).mean(-1)
    flat = toks.reshape(len(toks), -1)
    return {
        "name": name, "overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in overrides.items()},
        "tokens_per_frame": int(cfg.tokens_per_frame), "codebook_size": int(cfg.codebook_size),
        "steps": steps, "batch": batch, "seed": seed, "sec_per_step": round(sec_per_step, 4),
        "final_loss": {k: float(np.asarray(v)) for k, v in m.items() if np.ndim(v) == 0},
        "test_frames": int(len(test)), "distinct_test_pixel_frames": int(len({f.tobytes() for f in test})),
        "distinct_token_frames": int(len({t.tobytes() for t in flat})),
        "distinct_codes": int(len(np.unique(flat))),
        "token_change_steps": float((flat[1:] != flat[:-1]).any(1).mean()),
        "moving_pixel_fraction": float(moving.mean()),
        "fg_err": float(err[moving].mean()), "fg_err_median_frame": float(bg_err_median[moving].mean()),
        "fg_err_ratio": float(err[moving].mean() / bg_err_median[moving].mean()),
        "bg_err": float(err[~moving].mean()),
    }


def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m scripts.ch3.tokenizer_probe", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--train-frames", type=int, default=3000)
    ap.add_argument("--test-frames", type=int, default=500)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--only", nargs="+", default=list(CANDIDATES))
    args = ap.parse_args(argv)
    train, test = frames(0, args.train_frames), frames(1, args.test_frames)
    rows = []
    for seed in args.seeds:
        for name in args.only:
            t = time.time()
            row = probe(name, CANDIDATES[name], train, test, args.steps, args.batch, seed)
            row["wall_s"] = round(time.time() - t, 1)
            rows.append(row)
            print(json.dumps({k: row[k] for k in ("name", "seed", "distinct_token_frames", "token_change_steps",
                                                  "fg_err_ratio", "bg_err", "sec_per_step", "wall_s")}), flush=True)
            with open(args.out, "w") as f:  # rewritten after every row: an interrupted probe keeps what it measured
                json.dump({"device": "2-core CPU", "jax": jax.__version__, "args": vars(args), "rows": rows}, f,
                          indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
