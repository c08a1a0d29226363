"""Which config keys differ between a recorded chapter-2 run and a preset of today's code.

    python -m scripts.ch2.config_diff --preset medium FILE [FILE ...] [--json OUT]

FILE is a record a reward run wrote: its ``summary.json`` or ``separation.json`` (both hold ``config``; a
``summary.json`` since 2026-12-25 also ``env``, the PPO env's ExcavatorConfig), or its ``config.json`` (the
config alone). Keys are compared as they read back from JSON (dotted names, tuples as lists). Each differing
key is printed as ``key: recorded -> preset``; a key the record lacks (it predates the key) shows as
``(absent)``; a record without a config (older ones) is named as such. The PPO env's keys (``env.*``) are compared only where the record holds them; the preset's
are those ``experiment.ppo_env_config`` gives it. Exit status 0 when every file matches, 1 when one
differs or records no config, 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

ABSENT = "(absent)"


def recorded_config(path: pathlib.Path) -> dict:
    """``{"config": ..., "env": ...}`` (``env`` only where recorded) of a summary/separation/config JSON;
    ``{}`` for a JSON object that records no config."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: expected a JSON record of a reward run ({type(err).__name__}: {err})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(data).__name__}")
    if "config" in data:
        if not isinstance(data["config"], dict):
            raise ValueError(f"{path}: its 'config' entry is not an object")
        return {"config": data["config"], **({"env": data["env"]} if isinstance(data.get("env"), dict) else {})}
    if "operators" in data and "ppo" in data:  # a run's config.json: the config itself
        return {"config": data}
    return {}  # a record that predates config recording (or was assembled by hand): nothing to compare


def preset_config(name: str) -> dict:
    """``{"config": ..., "env": ...}`` of preset ``name`` today, as a run of it here would record them (the
    physics engine resolved as ``reward train`` resolves it: ``auto`` is the C engine on a CPU backend)."""
    import dataclasses

    import experiments
    from jaxprior.core.config import to_dict
    from jaxprior.envs import cphysics
    from jaxprior.envs.excavator.env import ExcavatorConfig
    from jaxprior.reward.experiment import ppo_env_config

    presets = experiments.presets("reward")
    if name not in presets:
        raise ValueError(f"unknown preset {name!r}; expected one of {sorted(presets)}")
    cfg = presets[name]()
    cfg = dataclasses.replace(cfg, physics=cphysics.resolve(cfg.physics, "preset"))
    return {"config": to_dict(cfg), "env": to_dict(ppo_env_config(cfg) or ExcavatorConfig())}


#: Keys whose default, when they were added, was not the behaviour before them: ``calibration`` came with
#: the calibrated operators as its default (commit 4979bdd, 2026-12-17), so a record without it was made on the
#: earlier, uncalibrated population; ``physics`` came with MuJoCo's C engine (``auto``: the C engine on a CPU,
#: 2026-12-25), so a record without it ran on MJX.
ADDED_WITH_A_NEW_DEFAULT = {"config.calibration": "uncalibrated", "config.physics": "mjx", "env.physics": "mjx"}


def class_defaults() -> dict:
    """``{"config": ..., "env": ...}``: what a key a record lacks stood for before the key existed. Each
    chapter-2 key was added with the earlier behaviour as its default, except those of
    :data:`ADDED_WITH_A_NEW_DEFAULT`, which hold the earlier value instead."""
    from jaxprior.core.config import flatten as flatten_config
    from jaxprior.core.config import to_dict
    from jaxprior.envs.excavator.env import ExcavatorConfig
    from jaxprior.reward.experiment import RewardExperimentConfig

    out = {"config": to_dict(RewardExperimentConfig()), "env": to_dict(ExcavatorConfig())}
    assert all(k in flatten_config(out) for k in ADDED_WITH_A_NEW_DEFAULT)  # the key still exists
    for dotted, value in ADDED_WITH_A_NEW_DEFAULT.items():
        section, key = dotted.split(".", 1)
        out[section] = {**out[section], key: value}
    return out


def config_diff(recorded: dict, preset: dict, defaults: dict | None = None) -> list[tuple[str, object, object]]:
    """``(dotted key, recorded value, preset value)`` for each key that differs, sorted. A key missing on one
    side has :data:`ABSENT` there, or, given ``defaults`` (:func:`class_defaults`), a key the record lacks is
    read as its default and shown as ``"<value> (absent: default)"``. ``env.*`` keys are compared only when
    ``recorded`` holds ``env``."""
    from jaxprior.core.config import flatten as flatten_config

    sections = [k for k in ("config", "env") if k in recorded]
    rec = flatten_config({k: recorded[k] for k in sections})
    pre = flatten_config({k: preset[k] for k in sections if k in preset})
    dflt = flatten_config({k: defaults[k] for k in sections if k in defaults}) if defaults else {}
    rows = []
    for key in sorted(set(rec) | set(pre)):
        a, b = rec.get(key, ABSENT), pre.get(key, ABSENT)
        if a is ABSENT and key in dflt:
            a = dflt[key]
            if a == b and isinstance(a, bool) == isinstance(b, bool):
                continue
            rows.append((key, f"{json.dumps(a)} (absent: default)", b))
            continue
        if a == b and isinstance(a, bool) == isinstance(b, bool):  # 3 == 3.0 is the same; True == 1 is not
            continue
        rows.append((key, a, b))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m scripts.ch2.config_diff", description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", required=True, help="a reward preset (jaxprior reward presets)")
    p.add_argument("files", nargs="+", type=pathlib.Path, help="summary.json / separation.json / config.json")
    p.add_argument("--json", type=pathlib.Path, help="also write {file: [[key, recorded, preset], ...]} here")
    p.add_argument("--absent-as-default", action="store_true",
                   help="read a key the record lacks as today's class default (the behaviour before the key existed)")
    args = p.parse_args(argv)
    try:
        preset = preset_config(args.preset)
        defaults = class_defaults() if args.absent_as_default else None
        diffs = {str(f): config_diff(recorded_config(f), preset, defaults) for f in args.files}
    except ValueError as err:
        print(f"config_diff: {err}", file=sys.stderr)
        return 2
    for f, rows in diffs.items():
        recorded = recorded_config(pathlib.Path(f))
        if not recorded:
            print(f"{f}: records no config, so nothing can be compared")
            diffs[f] = None
            continue
        env = "" if "env" in recorded else "; no env.* keys recorded"
        print(f"{f} vs preset {args.preset}: {len(rows)} key(s) differ{env}")
        for key, a, b in rows:
            show = [v if v is ABSENT or (isinstance(v, str) and v.endswith("(absent: default)")) else json.dumps(v)
                    for v in (a, b)]
            print(f"  {key}: {show[0]} -> {show[1]}")
    if args.json:
        args.json.write_text(json.dumps(diffs, indent=1) + "\n")
    return 0 if all(rows == [] for rows in diffs.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
