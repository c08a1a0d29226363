"""What a DART run's tokenizer makes of its replay (docs/results/ch3_cpu20.md, section 5).

Loads the newest checkpoint of RUN_DIR, encodes every stored frame of env stream 0 with the run's tokenizer and
prints one JSON line: distinct token frames (16 tokens each) against distinct pixel frames, the fraction of steps
whose tokens change, and the frequencies and entropy (nats) of the reward signs that the world model's reward
head must predict (its cross-entropy cannot go below that entropy without information from the tokens).

Usage: ``python -m scripts.ch3.replay_token_probe RUN_DIR``.
"""
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from jaxprior.core.commands import ArgumentParser
from jaxprior.dart.experiment import load_checkpoint

def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m scripts.ch3.replay_token_probe", description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", help="a dart train run directory")
    args = ap.parse_args(argv)
    agent, state, meta = load_checkpoint(args.run_dir)
    rep = state.replay
    frames = np.asarray(rep.frames[0]); rewards = np.asarray(rep.rewards[0]).astype(np.float64)
    n = frames.shape[0]  # the whole replay of stream 0 (the run collected exactly its capacity)
    enc = jax.jit(agent.tokens)
    toks = np.concatenate([np.asarray(enc(state.tokenizer, jnp.asarray(frames[i:i + 250]))) for i in range(0, n, 250)])
    changed = (toks[1:] != toks[:-1]).any(1)
    pix_changed = (frames[1:] != frames[:-1]).reshape(n - 1, -1).any(1)
    signs = np.sign(rewards)
    p = np.array([(signs == s).mean() for s in (-1, 0, 1)])
    h = float(-(p[p > 0] * np.log(p[p > 0])).sum())
    out = {"epoch": int(meta["epoch"]), "frames": int(n), "distinct_token_frames": int(len({t.tobytes() for t in toks})),
           "distinct_codes": int(len(np.unique(toks))), "steps_with_a_token_change": float(changed.mean()),
           "steps_with_a_pixel_change": float(pix_changed.mean()),
           "mean_tokens_changed_per_step": float((toks[1:] != toks[:-1]).sum(1).mean()),
           "reward_sign_freq_-1_0_+1": p.tolist(), "reward_sign_entropy_nats": h,
           "distinct_frames_pixels": int(len({f.tobytes() for f in frames}))}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
