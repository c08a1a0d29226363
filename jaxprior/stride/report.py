"""``report.md`` of ``stride train`` and ``stride adapt`` (thesis ch. 4), written from the files the run wrote.

:func:`write_train_report` (called by :func:`jaxprior.stride.experiment.train`) and
:func:`write_adapt_report` (:func:`jaxprior.stride.adaptation.run_adaptation`) put into the run directory: the
preset and the config keys that decide what ran, what ran (methods × behaviours with their PPO iterations and
whether the success threshold was met), the tables as Markdown — read back from the CSV files next to the
report (``speedup.csv`` for Fig. 4.5, ``forgetting.csv`` (STRIDE's rows labelled as holding by construction),
``final_composer.csv`` (each behaviour through the final STRIDE policy), ``reuse_matrix.csv`` with the row Gini
coefficients of ``reuse.json`` for Fig. 4.6, over the slots that exist and over all columns; ``table42.csv`` for
Table 4.2) — links to the figures that exist, and the
deviations from the thesis that the code names (:func:`deviations`, taken from the module docstrings so the
report cannot drift from the code).

Numbers are printed with :func:`cell` (4 significant digits; integers, booleans and text as written).
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
import re
from typing import Optional, Sequence

#: Modules (or ``module:function``) whose docstrings name the deviations from the thesis, in report order.
DEVIATION_MODULES = (
    "jaxprior.stride.curriculum",
    "jaxprior.stride.policy",
    "jaxprior.stride.amp",
    "jaxprior.stride.task_env",
    "jaxprior.stride.motion.motions",
    "jaxprior.stride.motion.amp_obs",
    "jaxprior.core.vq:ema_update",
)

_TRAIN_FIGURES = (
    ("speedup.png", "Fig. 4.5: baseline epochs ÷ STRIDE epochs"),
    ("forgetting.png", "forgetting: style of earlier behaviours after each behaviour"),
    ("reuse_matrix.png", "skill reuse over all slices"),
    ("reuse_matrix_earlier.png", "Fig. 4.6: skill reuse from earlier slices"),
    ("skill_trace.png", "skill trace of the last behaviour"),
    ("usage_slices.png", "codeword usage per slice over training"),
    ("curves.png", "success-test inputs per PPO iteration, with the thresholds"),
)


def cell(value) -> str:
    """A CSV or JSON value as a table cell: ``—`` for empty/None, integers and booleans as they are, other
    numbers with 4 significant digits, text unchanged."""
    if value is None or value == "":
        return "—"
    if isinstance(value, bool) or value in ("True", "False"):
        return str(value)
    text = str(value)
    if re.fullmatch(r"-?\d+", text):
        return text
    try:
        return f"{float(text):.4g}"
    except ValueError:
        return text


def _rst_to_md(text: str) -> str:
    text = re.sub(r":\w+:`~?([^`]+)`", lambda m: f"`{m.group(1).split('.')[-1]}`", text)
    return text.replace("``", "`")


def _bullets(doc: str, heading_line: int) -> list[str]:
    """The ``*`` bullets after line ``heading_line`` of ``doc`` until the first non-bullet paragraph."""
    lines, out, cur = doc.splitlines()[heading_line + 1:], [], None
    for line in lines:
        stripped = line.strip()
        if set(stripped) <= {"-"} and stripped:  # an RST underline
            continue
        if stripped.startswith("* "):
            if cur is not None:
                out.append(cur)
            cur = stripped[2:]
        elif stripped and cur is not None and line.startswith("  "):
            cur += " " + stripped
        elif not stripped:
            continue
        else:
            break
    if cur is not None:
        out.append(cur)
    return out


def deviations(modules: Sequence[str] = DEVIATION_MODULES) -> list[tuple[str, str]]:
    """``[(module, text)]``: every deviation from the thesis that a module's docstring names — each bullet of a
    section whose heading says "deviation", or else each sentence that says "deviation from" (its paragraph when
    the sentence is "This is a deviation ...") — with RST markup turned into Markdown."""
    import importlib

    found = []
    for name in modules:
        module, _, attr = name.partition(":")
        obj = importlib.import_module(module)
        doc = (getattr(obj, attr) if attr else obj).__doc__ or ""
        lines = doc.splitlines()
        heads = []  # the line ending each heading that says "deviation" (a colon, or an RST underline)
        for i, line in enumerate(lines):
            if "eviation" not in line or line.lstrip().startswith("*"):
                continue
            for j in (i, i + 1):
                if j < len(lines) and (lines[j].rstrip().endswith(":") or
                                       (j + 1 < len(lines) and set(lines[j + 1].strip()) == {"-"})):
                    heads.append(j + 1 if j + 1 < len(lines) and set(lines[j + 1].strip()) == {"-"} else j)
                    break
        items = [b for i in heads for b in _bullets(doc, i)]
        if not items:  # no such section: the sentence that names it ("This is a deviation": its paragraph)
            for para in re.split(r"\n\s*\n", doc):
                flat = " ".join(para.split())
                for sentence in re.split(r"(?<=[.!?])\s+(?=[A-Z])", flat):
                    if "eviation from" in sentence:
                        found.append((name, _rst_to_md(flat if sentence.startswith("This") else sentence)))
            continue
        found += [(name, _rst_to_md(b)) for b in items]
    return found


def csv_table(path: pathlib.Path, columns: Optional[Sequence[str]] = None) -> str:
    """The CSV file ``path`` as a Markdown table (``columns``: which, in order; default all), cells by :func:`cell`."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return "(empty)\n"
    cols = list(columns or rows[0].keys())
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def speedup_geomeans(path: pathlib.Path) -> dict[str, dict]:
    """Geometric mean of each ``speedup_vs_<baseline>`` column of ``speedup.csv`` over the behaviours after the
    first (the root has no earlier skill to reuse; the thesis reports a geometric mean, 1.36× in Order 2,
    without saying whether it includes the root): ``{baseline: {"geomean", "n", "censored"}}``, ``censored``
    counting ratios that are bounds."""
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if int(r["index"]) > 1]
    out = {}
    for key in (rows[0].keys() if rows else ()):
        if not key.startswith("speedup_vs_"):
            continue
        base = key[len("speedup_vs_"):]
        vals = [float(r[key]) for r in rows if r[key] not in ("", None)]
        if not vals or min(vals) <= 0:
            continue
        geo = float(math.exp(sum(math.log(v) for v in vals) / len(vals)))
        out[base] = {"geomean": geo, "n": len(vals),
                     "censored": sum(r.get(f"censored_vs_{base}") == "True" for r in rows if r[key] not in ("", None))}
    return out


def _config_lines(cfg: dict, preset: Optional[str]) -> list[str]:
    ppo = cfg.get("ppo", {})
    keys = ("env", "behaviours", "methods", "seed", "max_updates", "min_updates", "success_window",
            "style_threshold", "style_from_below", "task_threshold", "survival_threshold")
    lines = [f"Preset: `{preset}`." if preset else "Preset: none named (a config passed in Python)."]
    lines.append("Config (the keys that decide what ran; every key is in the checkpoints' metadata): "
                 + ", ".join(f"`{k}={cfg[k]}`" for k in keys if k in cfg)
                 + f", `ppo.num_envs={ppo.get('num_envs')}`, `ppo.rollout_length={ppo.get('rollout_length')}`.")
    return lines


#: The module naming Composite Motion's deviations (in a report only when the run had the method).
COMPOSITE_MODULE = "jaxprior.stride.composite"


def _deviation_lines(extra: Sequence[tuple[str, str]] = (), methods: Sequence[str] = ()) -> list[str]:
    lines = ["## Deviations from the thesis (as the code names them)", ""]
    found = list(extra) + deviations()
    if "composite_motion" in methods:
        found += deviations((COMPOSITE_MODULE,))
    for module, text in found:
        lines.append(f"* {text} (`{module}`)")
    return lines + [""]


def _figure_lines(out: pathlib.Path, figures) -> list[str]:
    lines = ["## Figures", ""]
    lines += [f"* [{title}]({name})" for name, title in figures if (out / name).exists()]
    return lines + [""]


def _final_composer_lines(out: pathlib.Path, names: Sequence[str], methods: Sequence[str]) -> list[str]:
    """The final-composer table (``final_composer.csv``), with the fine-tuned MLP after the last behaviour beside
    it when that method ran (its one controller is the same kind of measurement)."""
    with open(out / "final_composer.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    mlp = {}
    if "finetune" in methods:
        with open(out / "forgetting.csv", newline="") as f:
            mlp = {r["behaviour"]: r for r in csv.DictReader(f)
                   if r["method"] == "finetune" and r["after_index"] == str(len(names))}
    lines = ["## Forgetting through the final policy (`final_composer.csv`)", "",
             "Not guaranteed by the design: after the whole curriculum, each behaviour run through the final STRIDE "
             "policy (the last slot's composer over all slots, the final normaliser) and scored by its own "
             "discriminator, beside its figure at the end of its own training (same evaluation key)"
             + ("; the fine-tuned MLP after the last behaviour beside it." if mlp else "."), ""]
    head = ["behaviour", "style, own training", "style, final policy", "style change",
            "task, own training", "task, final policy", "task change"]
    if mlp:
        head += ["fine-tuned MLP style", "fine-tuned MLP task"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["behaviour"]] + [cell(r[k]) for k in ("own_style", "final_style", "style_change", "own_task",
                                                          "final_task", "task_change")]
        if mlp:
            m = mlp.get(r["behaviour"], {})
            cells += [cell(m.get("style")), cell(m.get("task"))]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def write_train_report(out: pathlib.Path, cfg: dict, summary: dict, preset: Optional[str] = None) -> pathlib.Path:
    """``out/report.md`` of a finished ``stride train`` run (``cfg``: the curriculum config as a dict; ``summary``:
    what :func:`~jaxprior.stride.experiment.train` returns)."""
    out = pathlib.Path(out)
    names, methods = summary["behaviours"], summary["methods"]
    lines = ["# STRIDE continual curriculum (thesis ch. 4): our run", ""]
    lines += _config_lines(cfg, preset) + [""]
    lines += ["## What ran", "",
              f"{len(methods)} method(s) × {len(names)} behaviour(s) (this call: {summary.get('wall_s', float('nan')):.0f} s) "
              f"(each behaviour until the success threshold or {cfg.get('max_updates')} PPO iterations):", "",
              "| method | behaviour | PPO iterations | epochs to threshold | threshold met |", "|---|---|---|---|---|"]
    for m in methods:
        for r in summary["results"][m]:
            lines.append(f"| {m} | {r['behaviour']} | {r['updates']} | {r['epochs_to_threshold']} | {r['reached']} |")
    lines.append("")
    if "frozen_check" in summary:
        ok = all(f is None or f["ok"] for f in summary["frozen_check"])
        lines += [f"STRIDE's earlier slots and codebook slices unchanged after each later behaviour: **{ok}** "
                  f"(active slices per behaviour {summary.get('active_slices')}).", ""]
    lines += ["## Speed-up (Fig. 4.5, `speedup.csv`)", "",
              "Epochs to the success threshold per method; speed-up = baseline epochs ÷ STRIDE epochs; `censored` "
              "marks a ratio where a run hit the cap (a bound, not a measurement).", "",
              csv_table(out / "speedup.csv")]
    geo = speedup_geomeans(out / "speedup.csv")
    if geo:
        lines += ["Geometric mean over behaviours 2 and later: " + "; ".join(
            f"vs {b} {cell(g['geomean'])}× ({g['n']} behaviours, {g['censored']} censored)" for b, g in geo.items()), ""]
    lines += ["## Forgetting (`forgetting.csv`)", "",
              "Mean per-step style and task reward of each behaviour, re-evaluated after each later behaviour.", ""]
    if "stride" in methods:
        lines += ["STRIDE's rows are unchanged **by construction**, a property of the design and not a measurement: "
                  "behaviour j is re-evaluated on slots ≤ j, and those are frozen (the check above). The forgetting "
                  "the design does not rule out is in the next section.", ""]
    lines += [csv_table(out / "forgetting.csv")]
    if (out / "final_composer.csv").exists():
        lines += _final_composer_lines(out, names, methods)
    if (out / "reuse_matrix.csv").exists() and (out / "reuse.json").exists():
        reuse = json.loads((out / "reuse.json").read_text())
        with open(out / "reuse_matrix.csv", newline="") as f:
            rows = list(csv.reader(f))
        head, body = rows[0], rows[1:]
        lines += ["## Skill reuse (Fig. 4.6, `reuse_matrix.csv`, Gini from `reuse.json`)", "",
                  "Row i: behaviour i's mean composer weight on each slice (slices after i do not exist yet: 0). "
                  "Gini (0: even, (m − 1)/m: one of m slices): **over the slots ≤ i** (the slots that exist while "
                  "behaviour i is learned; the primary figure; one slot for the root row: 0), and over all columns "
                  "(the missing slots counted as zeros, which inflates it).",
                  "", "| " + " | ".join(head + ["Gini, slots ≤ i", "Gini, all columns"]) + " |",
                  "|" + "---|" * (len(head) + 2)]
        lines += ["| " + " | ".join([r[0]] + [cell(v) for v in r[1:]] + [cell(g), cell(a)]) + " |"
                  for r, g, a in zip(body, reuse["gini_existing"], reuse["gini_all_columns"])]
        lines += ["", f"Mean Gini over rows 2-{len(body)}: **{cell(reuse['mean_gini_existing'])} over the slots ≤ i**, "
                      f"{cell(reuse['mean_gini_all_columns_rows2'])} over all columns; over all rows and columns "
                      f"{cell(reuse['mean_gini_all_columns'])} (the figure earlier reports gave). "
                      f"Clustering order {reuse['cluster_order']}.", ""]
    lines += _figure_lines(out, _TRAIN_FIGURES)
    lines += _deviation_lines(methods=methods)
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def write_adapt_report(out: pathlib.Path, summary: dict, table_md: str, preset: Optional[str] = None) -> pathlib.Path:
    """``out/report.md`` of a finished ``stride adapt`` run (``summary``: what
    :func:`~jaxprior.stride.adaptation.run_adaptation` returns; ``table_md``: Table 4.2 as Markdown)."""
    out = pathlib.Path(out)
    cfg = summary["curriculum"]
    lines = ["# STRIDE base-policy adaptation (thesis Table 4.2, Fig. 4.4): our run", ""]
    lines += _config_lines(cfg, preset) + [""]
    lines += ["## What ran", "",
              f"Base behaviour {summary['base']} trained once per method ({', '.join(summary['methods'])}), then "
              f"adapted separately to {', '.join(summary['targets'])} (task `{summary['task']}`; each run until the "
              f"success threshold or {summary['max_updates']} PPO iterations); this call took {summary['wall_s']:.0f} s.", "",
              "## Table 4.2 (epochs to the success threshold)", "",
              "`>N`: the cap was hit; `≤N`: passed at the first iteration the success test allows.", "",
              table_md, "",
              "Every column of `table42.csv` (speed-up = baseline epochs ÷ STRIDE epochs; `censored`: a bound):", "",
              csv_table(out / "table42.csv")]
    frozen = summary.get("frozen_check") or {}
    if frozen:
        lines += ["STRIDE's base slot unchanged after each adaptation: "
                  + ", ".join(f"{t} **{bool(f and f['ok'])}**" for t, f in frozen.items()) + ".", ""]
    lines += _figure_lines(out, (("adaptation_curves.png", "Fig. 4.4: style, task reward and episode length of "
                                                           "each target per PPO iteration"),))
    if "composite_motion" in summary["methods"]:
        cm = ("The thesis' baseline, Composite Motion (Xu et al. 2023a), is the method `composite_motion` "
              "(`jaxprior.stride.composite`): part discriminators, a multi-objective update with adaptive weights, "
              "and for each target the base frozen as the meta policy of a new cooperative policy; its deviations "
              "from the paper follow.")
    else:
        cm = ("The thesis' baseline, Composite Motion (Xu et al. 2023a), did not run (it is the method "
              "`composite_motion`, not in this run's `methods`).")
    lines += _deviation_lines([("jaxprior.stride.adaptation", cm)], summary["methods"])
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
