"""``jaxprior reward sweep SPEC --run-dir R``: many chapter-2 runs as one resumable command (issue #35, point 7).

The spec is a JSON file::

    {"preset": "medium", "common": ["physics=mujoco"],
     "cells": {"budget_1x": ["ppo.total_env_steps=65536"], "budget_3x": ["ppo.total_env_steps=196608"],
               "literal_140k": {"preset": "paper-literal", "set": []}, ...}}

Each cell is its preset (the spec's, or its own) with ``common`` then its own ``key=value`` overrides (:func:`jaxprior.core.config.override`),
run by :func:`jaxprior.reward.experiment.run` in ``R/<cell>/``: the ``reward train`` machinery, so a cell resumes
setting by setting and seed by seed from its PPO sub-runs' checkpoints. The cells run in the spec's order; a
cell with a ``summary.json`` is done and skipped. A cell's dataset is copied from an earlier cell that drew the
same population (operators, dataset_seed, calibration, physics) instead of simulated again; priors are fitted
per cell. ``R/sweep.json`` records the spec: a rerun may add cells, but a recorded cell's overrides (and ``common``)
must stay. At the end, ``R/frontier.md|json|csv|png`` pools every done cell's policies
(:func:`jaxprior.reward.frontier.write_report`). ``--list`` prints each cell's state and runs nothing.
"""

from __future__ import annotations

import json
import pathlib
import shutil
from typing import Any, Callable, Mapping

SPEC_FILE = "sweep.json"
#: The keys that decide an operator population (and so whether one cell's dataset serves another).
POPULATION_KEYS = ("operators", "dataset_seed", "calibration", "physics")


class SweepError(ValueError):
    """A malformed spec, or a run directory whose recorded spec the new one contradicts."""


def load_spec(path) -> dict:
    """The spec at ``path``, checked: ``preset`` (str), ``common`` (list of key=value), ``cells`` (name -> list)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise SweepError(f"spec {path}: not found; expected a JSON file "
                         '{"preset": P, "common": [...], "cells": {NAME: ["key=value", ...]}}')
    try:
        spec = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise SweepError(f"spec {path}: not valid JSON ({e})") from None
    return check_spec(spec, str(path))


def check_spec(spec: Any, where: str = "spec") -> dict:
    """The spec normalised: every cell as ``{"preset": P, "set": [key=value, ...]}`` (a cell given as a list
    takes the spec's preset)."""
    if not isinstance(spec, dict) or not isinstance(spec.get("preset"), str) or not isinstance(spec.get("cells"), dict):
        raise SweepError(f"{where}: expected an object with \"preset\" (a name) and \"cells\" (name -> list of key=value)")
    common = spec.get("common", [])
    cells = {}
    for name, cell in spec["cells"].items():
        if isinstance(cell, dict) and set(cell) <= {"preset", "set"} and isinstance(cell.get("preset", ""), str):
            cells[name] = {"preset": cell.get("preset", spec["preset"]), "set": cell.get("set", [])}
        else:
            cells[name] = {"preset": spec["preset"], "set": cell}
    lists = {"common": common, **{f"cell {k}": v["set"] for k, v in cells.items()}}
    for what, words in lists.items():
        if not isinstance(words, list) or not all(isinstance(w, str) and "=" in w for w in words):
            raise SweepError(f"{where}: {what} must be a list of \"key=value\" strings (or a cell "
                             f"{{\"preset\": P, \"set\": [...]}}), got {words!r}")
    if not cells:
        raise SweepError(f"{where}: \"cells\" is empty; expected at least one cell")
    for name in cells:
        if not name or not all(c.isalnum() or c in "_-." for c in name) or name.startswith("."):
            raise SweepError(f"{where}: cell name {name!r}: expected letters, digits, '_', '-', '.' (a directory name)")
    return {"preset": spec["preset"], "common": list(common), "cells": cells}


def cell_configs(spec: dict, presets: Mapping[str, Callable[[], Any]]) -> dict:
    """Cell name -> its config (a :class:`~jaxprior.core.config.ConfigError` names a bad override)."""
    from jaxprior.core import config as cfglib

    out = {}
    for name, cell in spec["cells"].items():
        if cell["preset"] not in presets:
            raise SweepError(f"cell {name}: preset {cell['preset']!r}: expected one of {sorted(presets)}")
        out[name] = cfglib.override(presets[cell["preset"]](), spec["common"] + cell["set"])
    return out


def merge_recorded(run_dir: pathlib.Path, spec: dict) -> dict:
    """``spec`` checked against ``run_dir/sweep.json`` (new cells may be added; recorded ones must not change)."""
    recorded_path = run_dir / SPEC_FILE
    if not recorded_path.exists():
        return spec
    recorded = check_spec(json.loads(recorded_path.read_text()), str(recorded_path))
    for key in ("common",):
        if recorded[key] != spec[key]:
            raise SweepError(f"{run_dir} holds a sweep with {key} {recorded[key]!r}, this spec has {spec[key]!r}; "
                             "use another --run-dir, or the recorded spec")
    for name, words in recorded["cells"].items():
        if name in spec["cells"] and spec["cells"][name] != words:
            raise SweepError(f"{run_dir}: cell {name} was recorded with {words}, this spec has "
                             f"{spec['cells'][name]}; name the changed cell anew")
    return spec


def cell_state(cell_dir: pathlib.Path, cfg) -> dict:
    """``state`` (done | started | pending) and how many PPO sub-runs hold a checkpoint / finished."""
    from jaxprior.reward.experiment import STARTED_MARKS, has_checkpoint

    subs = [cell_dir / "ppo" / s / f"seed{k}" for s in cfg.settings for k in cfg.seeds]
    with_ckpt = sum(has_checkpoint(p) for p in subs if p.is_dir())
    if (cell_dir / "summary.json").is_file():
        state = "done"
    elif any((cell_dir / m).exists() for m in STARTED_MARKS):
        state = "started"
    else:
        state = "pending"
    return {"state": state, "sub_runs": len(subs), "with_checkpoint": with_ckpt,
            "agent_steps": cfg.ppo.total_env_steps * len(subs)}


def plan(spec: dict, run_dir, presets) -> list[dict]:
    """Every cell in order: ``name``, ``overrides``, ``config`` and :func:`cell_state`."""
    run_dir = pathlib.Path(run_dir)
    cfgs = cell_configs(spec, presets)
    return [{"name": n, "preset": spec["cells"][n]["preset"], "overrides": spec["common"] + spec["cells"][n]["set"],
             "config": c, **cell_state(run_dir / n, c)} for n, c in cfgs.items()]


def _population(cfg) -> tuple:
    return tuple(getattr(cfg, k) for k in POPULATION_KEYS)


def share_dataset(run_dir: pathlib.Path, cells: list[dict], target: dict) -> pathlib.Path | None:
    """Copy into ``target``'s directory the dataset of an earlier cell with the same population; returns its
    source (None when ``target`` has one already or no cell matches)."""
    dest = run_dir / target["name"] / "dataset"
    if (dest / "index.csv").exists():
        return None
    for c in cells:
        src = run_dir / c["name"] / "dataset"
        if c is not target and _population(c["config"]) == _population(target["config"]) and (src / "index.csv").exists():
            if dest.exists():
                shutil.rmtree(dest)  # a partial copy or simulation: index.csv is written last by make_dataset
            shutil.copytree(src, dest)
            return src
    return None


def format_plan(cells: list[dict]) -> str:
    lines = [f"{'cell':24s} {'state':8s} sub-runs (ckpt/all)  agent steps  preset and overrides"]
    for c in cells:
        lines.append(f"{c['name']:24s} {c['state']:8s} {c['with_checkpoint']:>4d}/{c['sub_runs']:<14d} "
                     f"{c['agent_steps']:>11,d}  {c['preset']} {' '.join(c['overrides'])}")
    lines.append(f"total: {sum(c['agent_steps'] for c in cells):,d} agent steps in {sum(c['sub_runs'] for c in cells)} "
                 f"sub-runs; {sum(c['state'] == 'done' for c in cells)}/{len(cells)} cells done")
    return "\n".join(lines)


def run_sweep(spec: dict, run_dir, presets, *, show_progress: bool = True,
              runner: Callable | None = None) -> dict:
    """Run every cell not done (``runner(cfg, cell_dir, resume=...)``, default
    :func:`jaxprior.reward.experiment.run`), then write the frontier report; returns
    ``{"cells": [...states after], "frontier": path or None}``."""
    from jaxprior.reward import frontier

    run_dir = pathlib.Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise SweepError(f"--run-dir {run_dir} is a file; expected a directory")
    spec = merge_recorded(run_dir, spec)
    cells = plan(spec, run_dir, presets)  # every override checked before anything is written
    run_dir.mkdir(parents=True, exist_ok=True)
    recorded = json.loads((run_dir / SPEC_FILE).read_text()) if (run_dir / SPEC_FILE).exists() else {"cells": {}}
    (run_dir / SPEC_FILE).write_text(json.dumps({**spec, "cells": {**recorded["cells"], **spec["cells"]}}, indent=1) + "\n")
    if runner is None:
        from jaxprior.reward.experiment import run as runner
    for c in cells:
        if c["state"] == "done":
            continue
        share_dataset(run_dir, cells, c)
        if show_progress:
            print(f"sweep: cell {c['name']} ({c['state']}): {c['preset']} {' '.join(c['overrides'])}", flush=True)
        runner(c["config"], run_dir / c["name"], resume=c["state"] == "started", show_progress=show_progress)
    after = plan(spec, run_dir, presets)
    done = [c for c in after if c["state"] == "done"]
    records = []
    for c in done:
        records += frontier.load_records(run_dir / c["name"], label=c["name"])
    out = None
    if records:
        records, _ = frontier.dedupe(records)
        out = run_dir / "frontier"
        frontier.write_report(records, out, title=f"Sweep {run_dir}: the task-solving frontier",
                              notes=f"Cells: {', '.join(c['name'] for c in done)} (preset {spec['preset']}).\n")
    return {"cells": after, "frontier": out}
