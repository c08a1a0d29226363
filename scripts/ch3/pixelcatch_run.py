"""One DART run on PixelCatch at the ``minatar-tiny`` preset with overrides, then a random baseline: the runs A-D of
``docs/results/ch3_minatar_20261225.md``.

``python -m scripts.ch3.pixelcatch_run RUN_DIR [key=value ...]`` trains with :func:`jaxprior.dart.experiment.train`
(the real trainer) and prints the test-mode mean return, the wall and CPU seconds, and the mean return of 1,024
first episodes of a uniform-random policy. Run D: ``epochs=32 collect_epochs=32 tokenizer_steps=10
world_model_steps=40 actor_critic_steps=20 policy.entropy_weight=0.01 checkpoint_every=8
tokenizer.codebook_size=16``.
"""

from __future__ import annotations

import argparse
import sys
import time


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m scripts.ch3.pixelcatch_run", description=__doc__.split("\n")[0])
    p.add_argument("run_dir")
    p.add_argument("overrides", nargs="*", help="key=value overrides of the minatar-tiny preset")
    args = p.parse_args(argv)
    import jax
    import numpy as np

    from experiments import dart as presets
    from jaxprior.core import config as cfglib
    from jaxprior.dart import experiment, jax_env
    from jaxprior.envs import minatar

    try:
        cfg = cfglib.override(presets.minatar_tiny(), args.overrides)
    except (cfglib.ConfigError, ValueError) as e:
        print(f"pixelcatch_run: {e}", file=sys.stderr)
        return 2
    t, c = time.time(), time.process_time()
    s = experiment.train(cfg, args.run_dir, show_progress=False)
    print("eval", s["eval_mean"], "wall", time.time() - t, "cpu", time.process_time() - c, flush=True)
    r = jax_env.random_returns(minatar.make(cfg.game), 1024, minatar.episode_length(cfg.game), jax.random.PRNGKey(7))
    print("random", float(np.mean(np.asarray(r))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
