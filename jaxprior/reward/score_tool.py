"""Trainee feedback (thesis §2.2.1: "a real-time feedback mechanism for excavator operators that predicts
their scores"), behind ``jaxprior reward score SESSION_FILE [--prior PATH] [--json] [--plot PNG]``
(:mod:`jaxprior.reward.cli`).

For a recorded session (our dataset format, :mod:`jaxprior.reward.dataset`; real simulator logs in the
same format work too) it prints the per-step dynamic and safety reward terms of the frozen expert prior,
the learned score of the session (:func:`jaxprior.reward.kl_reward.session_score`, aggregate ``total``: the
average of Σ_t (R_D − 1) and Σ_t (R_S − 1), 0 at best, more negative for every step away from the experts,
as Table 2.2 loses points per infraction; the per-step means are given beside it), the
Table 2.2 score from the session's own counters when it has them, and the moments where the trainee went
wrong: maximal runs of steps where R_D or R_S fell below 0 (outside what 95 % of expert windows reach,
see :mod:`jaxprior.reward.kl_reward`), each with the infractions recorded there. A plot of both terms
with those moments shaded is written next to the session file (or to ``--plot``).

A prior is only valid for the operator population it was fitted on: its calibration (recorded by
:func:`jaxprior.reward.kl_reward.save_prior`) and, for a simulated session, that of the dataset the session
file sits in (:func:`jaxprior.reward.dataset.dataset_calibration`) must agree, or :func:`feedback` refuses.
"""

from __future__ import annotations

import pathlib

import numpy as np

from jaxprior.reward import kl_reward
from jaxprior.reward.dataset import dataset_calibration, load_session
from jaxprior.envs.excavator.events import COUNTERS, score as table_score


def low_segments(values: np.ndarray, offset: int, threshold: float = 0.0, min_len: int = 3) -> list[tuple[int, int]]:
    """Maximal runs (start, end) inclusive, in session steps, where ``values < threshold`` for ≥ ``min_len`` steps."""
    below = np.asarray(values) < threshold
    out, start = [], None
    for i, b in enumerate(np.append(below, False)):
        if b and start is None:
            start = i
        elif not b and start is not None:
            if i - start >= min_len:
                out.append((start + offset, i - 1 + offset))
            start = None
    return out


def feedback(session_path: str | pathlib.Path, prior_path: str | pathlib.Path) -> dict:
    """All feedback for one session as a JSON-serialisable dict (see the module docstring).

    Raises ``ValueError`` when the prior was fitted on another calibration than the session's dataset. A prior
    fitted at an agent rate of k frames per step (:func:`~jaxprior.reward.kl_reward.prior_frames_per_step`)
    scores the session resampled to that rate (:meth:`~jaxprior.reward.dataset.Session.at_rate`), so ``steps``
    and every step index are rows at that rate."""
    prior = kl_reward.load_prior(prior_path)
    rate = kl_reward.prior_frames_per_step(prior_path)
    session = load_session(session_path).at_rate(rate)
    prior_cal = kl_reward.prior_calibration(prior_path)
    session_cal = dataset_calibration(pathlib.Path(session_path).parent)
    if prior_cal is not None and session_cal is not None and prior_cal != session_cal:
        raise ValueError(
            f"{prior_path} was fitted on operators of calibration={prior_cal}, but {session_path} comes from a "
            f"dataset of calibration={session_cal}; score it with a prior fitted on that dataset's calibration "
            f"(`jaxprior reward fit-priors calibration={session_cal} ...`)")
    r = kl_reward.session_rewards(prior, session)
    window = prior.dyn_config.window
    dyn = np.asarray(r["dynamic"], np.float64)  # one value per full window, ending at step first+i
    first = min(window, session.steps) - 1  # a session shorter than a window: one padded window (session_rewards)
    saf = np.asarray(r["safety"], np.float64)  # one value per step
    counts = {c: float(np.sum(session[c])) for c in COUNTERS if c in session.columns}
    mistakes = []
    for term, values, offset in (("dynamic", dyn, first), ("safety", saf, 0)):
        for a, b in low_segments(values, offset):
            hit = {c: int(np.sum(session[c][a : b + 1])) for c in counts if np.sum(session[c][a : b + 1]) > 0}
            mistakes.append({"term": term, "start_step": a, "end_step": b,
                             "min_reward": float(values[a - offset : b - offset + 1].min()), "infractions": hit})
    mistakes.sort(key=lambda m: m["start_step"])
    learned = kl_reward.session_score(r, "total")["combined"]  # session_rewards gives >= 1 dynamic value
    learned_mean = kl_reward.session_score(r, "mean")["combined"]
    return {
        "session": session.session_id,
        "steps": session.steps,
        "frames_per_step": rate,
        "prior_calibration": prior_cal,
        "session_calibration": session_cal,
        "learned_score": learned,
        "learned_score_aggregate": "total",
        "learned_score_mean": learned_mean,
        "mean_dynamic_reward": float(dyn.mean()),
        "mean_safety_reward": float(saf.mean()),
        "table_2_2_score": table_score(counts) if counts else None,
        "infractions": counts,
        "mistakes": mistakes,
        "per_step": {"dynamic_first_step": first, "dynamic": dyn.tolist(), "safety": saf.tolist()},
    }


def default_plot_path(session: str | pathlib.Path, prior: str | pathlib.Path) -> pathlib.Path:
    """Where ``reward score`` writes its plot unless told: ``feedback/<session>.feedback.png`` beside the prior
    (``runs/reward/feedback/``), so the dataset directory stays the sessions it holds."""
    return pathlib.Path(prior).parent / "feedback" / (pathlib.Path(session).stem + ".feedback.png")


def plot_feedback(fb: dict, path: pathlib.Path) -> pathlib.Path:
    """The per-step reward terms of one session with the low stretches shaded (each shade in the legend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 3.5))
    d0 = fb["per_step"]["dynamic_first_step"]
    ax.plot(np.arange(d0, d0 + len(fb["per_step"]["dynamic"])), fb["per_step"]["dynamic"], label="dynamic reward R_D")
    ax.plot(np.arange(len(fb["per_step"]["safety"])), fb["per_step"]["safety"], label="safety reward R_S")
    shaded = set()
    for m in fb["mistakes"]:
        term = m["term"]
        label = None if term in shaded else f"{term} reward low (a mistake)"
        shaded.add(term)
        ax.axvspan(m["start_step"], m["end_step"], color="red" if term == "safety" else "orange", alpha=0.15,
                   label=label)
    ax.axhline(0.0, color="k", lw=0.5, label="0 (below it: marked as a mistake)")
    rate = int(fb.get("frames_per_step", 1) or 1)
    ax.set_xlabel("step (60 Hz)" if rate == 1 else f"agent step ({rate} frames of 60 Hz each, the prior's rate)")
    ax.set_ylabel("reward per step (1 = expert-like)")
    ax.set_ylim(-1.05, 1.05)
    ax.set_title(f"session {fb['session']}: learned score {fb['learned_score']:.1f} (total)"
                 + (f", Table 2.2 score {fb['table_2_2_score']:.0f}" if fb["table_2_2_score"] is not None else ""))
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

