"""``jaxprior metrics atari SCORES.csv ...``: the command line of the Atari 100k metrics (thesis §3.4,
:mod:`jaxprior.eval.metrics`): the report on stdout (ours and, with ``--compare``, Table 3.1's published columns),
``--json`` (one JSON object as the last line) and ``--out`` (performance profile, probability of improvement and
aggregate plots, :mod:`jaxprior.eval.plots`).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
from collections.abc import Sequence
from typing import Any

from jaxprior.core import commands
from jaxprior.eval import plots
from jaxprior.eval.atari_scores import GAMES, METHODS, PUBLISHED, PUBLISHED_SUMMARY
from jaxprior.eval.metrics import (AGGREGATES, ScoresFileError, aggregates, human_normalized, load_scores_csv,
                                   performance_profile, performance_profile_ci, probability_of_improvement_ci,
                                   published_matrix, summarize)


def _fmt(v: float | None, width: int = 10, digits: int = 1) -> str:
    if v is None:
        return "-".rjust(width)
    return f"{v:{width}.{digits}f}"


#: The mark on every figure computed from scores that are not Atari 100k scores (``--allow-capped``).
CAPPED = "  [capped: not a benchmark score]"


def _print_report(summary: dict[str, Any], compare: bool, published: dict[str, dict[str, float]],
                  poi: dict[str, tuple[float, float, float]] | None, out=None,
                  capped_games: Sequence[str] = ()) -> None:
    """The report; with scores off the protocol (``capped_games`` names their games), every per-game row of
    such a game and every aggregate carries :data:`CAPPED`, and ``poi`` is ``None``: no probability of
    improvement against published scores is printed, since a capped score is not comparable with them."""
    out = sys.stdout if out is None else out
    games = summary["games"]
    capped = {g.lower() for g in capped_games}
    mark_all = CAPPED if capped else ""
    pct = int(round(100 * summary["level"]))
    print(
        f"Atari 100k metrics of {summary['source']}: {summary['n_games']} games x {summary['n_runs']} runs; "
        f"{pct}% stratified-bootstrap CIs ({summary['reps']} reps, seed {summary['seed']})",
        file=out,
    )
    header = f"{'game':16s}{'ours raw':>11s}{'ours HNS':>10s}"
    if compare:
        header += "  |" + "".join(f"{m:>11s}" for m in METHODS) + "   (published raw, Table 3.1)"
    print(header, file=out)
    for g in games:
        line = f"{g:16s}{summary['per_game_raw'][g]:11.1f}{summary['per_game'][g]:10.3f}"
        if compare:
            line += "  |" + "".join(_fmt(PUBLISHED[m][g], 11) for m in METHODS)
        print(line + (CAPPED if g.lower() in capped else ""), file=out)
    print("", file=out)
    print(f"{'aggregate (HNS)':16s}{'ours':>10s}   {pct}% CI", file=out)
    for k in AGGREGATES:
        lo, hi = summary["ci"][k]
        if k == "superhuman":
            print(f"{'#superhuman':16s}{summary[k]:10d}   [{lo:.0f}, {hi:.0f}] of {summary['n_games']}{mark_all}",
                  file=out)
        else:
            print(f"{k:16s}{summary[k]:10.3f}   [{lo:.3f}, {hi:.3f}]{mark_all}", file=out)
    if not compare:
        return
    print("", file=out)
    subset = "" if len(games) == len(GAMES) else f" over the {len(games)} games above"
    print(f"published methods{subset}: recomputed from the per-game means of Table 3.1 "
          f"(printed summary row of Table 3.1 in brackets; IQM/OG there are over runs)", file=out)
    print(f"{'method':12s}" + "".join(f"{k:>22s}" for k in AGGREGATES), file=out)
    for m in METHODS:
        cells = []
        for k in AGGREGATES:
            v = published[m][k]
            printed = PUBLISHED_SUMMARY[m][k] if len(games) == len(GAMES) else None
            p = "-" if printed is None else (f"{printed:d}" if k == "superhuman" else f"{printed:.3f}")
            s = f"{v:d}" if k == "superhuman" else f"{v:.3f}"
            cells.append(f"{s} [{p}]".rjust(22))
        print(f"{m:12s}" + "".join(cells), file=out)
    print("", file=out)
    if poi is None:
        print("probability of improvement P(ours > method): not computed: scores from capped test episodes are "
              "not comparable with the published ones", file=out)
        return
    print("probability of improvement P(ours > method), published columns as single-run matrices:", file=out)
    for m in METHODS:
        p, lo, hi = poi[m]
        print(f"  P(ours > {m:9s}) = {p:.3f}   [{lo:.3f}, {hi:.3f}]", file=out)


#: The files ``--out`` receives.
PLOTS = ("performance_profile.png", "probability_of_improvement.png", "aggregates.png")


def build_parser() -> argparse.ArgumentParser:
    p = commands.ArgumentParser(
        prog="jaxprior metrics",
        description="Atari 100k metrics (thesis §3.4, Agarwal et al. 2021): HNS, mean/median/IQM/optimality "
        "gap/#superhuman with stratified-bootstrap CIs, performance profiles, probability of improvement.",
    )
    p.add_argument("suite", choices=["atari"], help="benchmark suite (only 'atari': Atari 100k)")
    p.add_argument("scores", help="CSV with columns game, seed, score (one row per run and game)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the results as the last line")
    p.add_argument("--compare", action="store_true",
                   help="show the published Table 3.1 columns (SPR, DreamerV3, TWM, IRIS, DART) beside ours, "
                   "their aggregates and P(ours > method)")
    p.add_argument("--out", default=None,
                   help="directory for performance_profile.png, probability_of_improvement.png, aggregates.png")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap replicates (default 2000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default 0)")
    p.add_argument("--force", action="store_true", help="overwrite the plots in --out if they already exist")
    p.add_argument("--allow-capped", action="store_true",
                   help="accept scores whose protocol column is not atari100k (e.g. capped test episodes); flagged")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``jaxprior metrics atari SCORES.csv [--json] [--compare] [--out DIR [--force]] [--reps N] [--seed S]``.

    ``argv`` is everything after ``jaxprior metrics``. Returns 0, or 2 with one line on stderr for a
    bad scores file or argument (plots already in ``--out`` are kept unless ``--force``).
    """
    args = build_parser().parse_args(argv)
    try:
        if args.reps < 1:
            raise ValueError(f"--reps must be a positive integer, got {args.reps}")
        if args.out is not None and os.path.exists(args.out) and not os.path.isdir(args.out):
            raise ValueError(f"--out {args.out} is a file; expected a directory for the plots (or a new path)")
        existing = [str(pathlib.Path(args.out) / n) for n in PLOTS if (pathlib.Path(args.out) / n).exists()] if args.out else []
        if existing and not args.force:
            raise ValueError(f"{', '.join(existing)} already exists; pass --force to overwrite, or choose another --out")
        table = load_scores_csv(args.scores)
        if table.off_protocol and not args.allow_capped:
            where, what = table.off_protocol[0]
            raise ValueError(f"{len(table.off_protocol)} score(s) were not evaluated under the Atari 100k protocol "
                             f"(first: {where}: {what}); they are not benchmark scores; pass --allow-capped to compute "
                             "the metrics anyway (the output then says so)")
        summary = summarize(table, reps=args.reps, seed=args.seed)
        if table.off_protocol:
            summary["off_protocol"] = [f"{w}: {v}" for w, v in table.off_protocol]
    except (ScoresFileError, ValueError) as e:
        print(f"jaxprior metrics: {e}", file=sys.stderr)
        return 2

    games = summary["games"]
    ours = human_normalized(table.matrix(), games)
    published = {m: aggregates(published_matrix(m, games)) for m in METHODS}
    capped = bool(table.off_protocol)
    poi = None if capped else {
        m: probability_of_improvement_ci(ours, published_matrix(m, games), reps=args.reps, seed=args.seed)
        for m in METHODS
    }
    if capped:
        print(f"WARNING: {len(table.off_protocol)} of these scores were not evaluated under the Atari 100k protocol "
              f"(e.g. {table.off_protocol[0][1]}): not comparable with published results; every figure below is "
              "marked, and no probability of improvement is computed.")
    _print_report(summary, args.compare, published, poi, capped_games=table.off_protocol_games)

    if args.out is not None:
        out_dir = pathlib.Path(args.out)
        out_dir.mkdir(parents=True, exist_ok=True)
        taus, prof, lo, hi = performance_profile_ci(ours, reps=args.reps, seed=args.seed)
        profiles = {"ours": (prof, lo, hi)}
        for m in METHODS:
            profiles[f"{m} (1 run)"] = (performance_profile(published_matrix(m, games), taus),)
        mark = "CAPPED test episodes, not benchmark scores: " if capped else ""
        written = [
            plots.plot_performance_profiles(taus, profiles, out_dir / "performance_profile.png",
                                            title=f"{mark}Atari 100k performance profile ({len(games)} games)"),
        ]
        if poi is not None:  # with capped scores there is no probability of improvement to draw
            written.append(plots.plot_probability_of_improvement(
                {f"ours > {m}": poi[m] for m in METHODS}, out_dir / "probability_of_improvement.png",
                title="P(ours > method); published columns as single runs"))
        agg = {"ours": {k: (summary[k], *summary["ci"][k]) for k in AGGREGATES if k != "superhuman"}}
        for m in METHODS:
            agg[m] = {k: (published[m][k],) for k in AGGREGATES if k != "superhuman"}
        title = f"{mark}Human-normalised aggregates (ours: 95% CI; published: from the per-game means of Table 3.1)"
        written.append(plots.plot_aggregate_intervals(agg, out_dir / "aggregates.png", title=title))
        print("wrote " + ", ".join(str(p) for p in written))

    if args.json:
        result = dict(summary)
        result["capped"] = capped
        if args.compare:
            result["published"] = published
            result["probability_of_improvement"] = (None if poi is None else
                                                    {m: {"p": p, "ci": [lo, hi]} for m, (p, lo, hi) in poi.items()})
        print(json.dumps(result))
    return 0
