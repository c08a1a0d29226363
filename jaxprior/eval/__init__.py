"""Evaluation of thesis chapter 3 (Atari 100k, Crafter): reference scores, robust metrics, plots.

A leaf package: it imports nothing of jaxprior outside ``jaxprior.eval``, so environments and chapters
can both rely on it.

* :mod:`jaxprior.eval.atari_scores` — the 26 Atari 100k games (the one list of them), random/human
  scores and the published columns of Table 3.1;
* :mod:`jaxprior.eval.crafter_score` — Crafter's 22 achievements, success rates and the Crafter score
  (Hafner 2021, Eq. 1);
* :mod:`jaxprior.eval.metrics` — HNS, mean/median/IQM/optimality gap/#superhuman, stratified
  bootstrap CIs, performance profiles, probability of improvement, ``summarize`` and the CLI ``main``;
* :mod:`jaxprior.eval.plots` — Agg-canvas figures (profiles, probability of improvement, aggregates).

Names are imported lazily, so ``python -m jaxprior.eval.metrics`` runs the module only once.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "atari_scores": ("GAMES", "HUMAN", "METHODS", "PUBLISHED", "PUBLISHED_SUMMARY", "RANDOM", "ERRATA"),
    "crafter_score": ("ACHIEVEMENTS", "crafter_score", "finished_episodes", "score_from_episodes", "success_rates"),
    "metrics": (
        "ScoresFileError", "ScoreTable", "aggregate_iqm", "aggregate_mean", "aggregate_median", "aggregates",
        "aggregate_intervals", "human_normalized", "load_scores_csv", "optimality_gap", "performance_profile",
        "performance_profile_ci", "probability_of_improvement", "probability_of_improvement_ci",
        "stratified_bootstrap", "summarize", "superhuman_count",
    ),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"jaxprior.eval.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'jaxprior.eval' has no attribute {name!r}")
