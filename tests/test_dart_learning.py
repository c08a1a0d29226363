"""DART learns (thesis ch. 3): the real trainer on a JAX pixel game beats a uniform-random policy.

``experiments.dart.minatar_tiny`` on PixelCatch (8 x 8 x 2 frames, ours: ``jaxprior/envs/minatar.py``): the
whole loop — collection, tokenizer, world model, imagination and actor-critic — runs through
:func:`jaxprior.dart.experiment.train` as compiled chunks of epochs (:meth:`DartAgent.run_epochs`). The policy
acts in the real game only to collect data; it is trained on imagined trajectories alone, so beating random in
the real test episodes needs a tokenizer that draws ball and paddle, a world model that predicts the catch reward
and the episode end, and an actor-critic that learns from them.

The test can fail: with the world model's imagined rewards zeroed (no reward signal in imagination) or the
imagination horizon's rewards replaced by noise, the same run stays at random
(``docs/results/ch3_minatar_learning_test_20261225.md`` records both runs). Cost: one DART run, about
2-3 minutes on 2 cores (compilation included).
"""

import jax
import numpy as np
import pytest

from experiments import dart as presets
from jaxprior.dart import experiment, jax_env
from jaxprior.envs import minatar

#: The run, not its compilation, dominates: keep XLA's optimisation passes (tests/conftest.py).
XLA_OPTIMISED = True

#: Margin over the random policy's mean return (returns are +1 / -1 per episode: 0.5 = 25 points more catches).
MARGIN = 0.5


def learning_run(tmp_path, cfg=None):
    cfg = presets.minatar_tiny() if cfg is None else cfg
    summary = experiment.train(cfg, tmp_path / "run", show_progress=False)
    random = np.asarray(jax_env.random_returns(minatar.make(cfg.game), 1024, minatar.episode_length(cfg.game),
                                               jax.random.PRNGKey(cfg.seed + 7)))
    return summary, float(random.mean())


@pytest.mark.slow
def test_dart_beats_random_on_pixel_catch(tmp_path):
    summary, random = learning_run(tmp_path)
    assert summary["env_steps"] == presets.minatar_tiny().epochs * 8 * 8
    assert summary["eval_mean"] > random + MARGIN, (summary["eval_mean"], random)
