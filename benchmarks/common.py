"""What every benchmark result carries: device, library versions, the config and the figures.

:func:`write_result` never replaces a file: each record is written under a new, dated name
(``<name>_<device>_<YYYYMMDD>.json``, then ``..._<YYYYMMDD>b.json``, ``c``, ... when that exists), so that
``make bench`` cannot overwrite a committed result (``benchmarks/results/*`` is history). ``force=True``
(or ``JAXPRIOR_BENCH_FORCE=1``) rewrites the undated ``<name>_<device>.json`` instead, for scratch folders.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import pathlib
import platform
import string

import jax

RESULTS = pathlib.Path(__file__).resolve().parent / "results"


def versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("jax", "jaxlib", "flax", "optax", "brax", "mujoco", "mujoco-mjx", "orbax-checkpoint"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def device_info() -> dict:
    d = jax.devices()[0]
    return {
        "platform": d.platform,
        "device_kind": d.device_kind,
        "device_count": jax.device_count(),
        "cpu_count": os.cpu_count(),
        "host": platform.node(),
    }


def device_tag() -> str:
    d = jax.devices()[0]
    return (d.device_kind if d.platform != "cpu" else f"cpu{os.cpu_count()}").replace(" ", "_").lower()


def new_result_path(out_dir: pathlib.Path, stem: str, today: datetime.date | None = None) -> pathlib.Path:
    """``out_dir/<stem>_<YYYYMMDD>.json``, or the first of ``..._<YYYYMMDD>b.json``, ``c``, ... that does not exist."""
    day = (today or datetime.datetime.now(datetime.timezone.utc).date()).strftime("%Y%m%d")
    for letter in [""] + list(string.ascii_lowercase[1:]):
        path = out_dir / f"{stem}_{day}{letter}.json"
        if not path.exists():
            return path
    raise FileExistsError(f"write_result: {out_dir}/{stem}_{day}[b-z].json all exist; move some away or pass force=True")


def write_result(name: str, config: dict, figures: dict, out_dir: pathlib.Path | None = None,
                 force: bool | None = None) -> pathlib.Path:
    """Write one record as JSON (and print it as one line); return its path. Never replaces an existing file
    unless ``force`` (default: the environment variable ``JAXPRIOR_BENCH_FORCE=1``)."""
    out_dir = pathlib.Path(out_dir or os.environ.get("JAXPRIOR_BENCH_OUT") or RESULTS)
    out_dir.mkdir(parents=True, exist_ok=True)
    if force is None:
        force = os.environ.get("JAXPRIOR_BENCH_FORCE", "") == "1"
    record = {
        "benchmark": name,
        "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "device": device_info(),
        "versions": versions(),
        "config": config,
        "figures": figures,
    }
    stem = f"{name}_{device_tag()}"
    path = out_dir / f"{stem}.json" if force else new_result_path(out_dir, stem)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2, default=str) + "\n")
    os.replace(tmp, path)  # whole file or none: an interruption leaves no half-written record
    print(json.dumps(record, default=str))
    return path
