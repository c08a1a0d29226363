"""Named experiment presets: ``cpu`` (minutes on a 2-core laptop) and larger ones per chapter.

``get(chapter, preset)`` returns a frozen config; the CLI applies ``key=value`` overrides on top.
"""

from __future__ import annotations

import importlib

#: chapter -> module in this package holding a ``PRESETS`` dict of name -> zero-argument factory.
CHAPTERS = {"ppo": "experiments.ppo", "reward": "experiments.reward", "stride": "experiments.stride", "dart": "experiments.dart"}


def presets(chapter: str) -> dict:
    if chapter not in CHAPTERS:
        raise ValueError(f"unknown chapter {chapter!r}; expected one of {sorted(CHAPTERS)}")
    return importlib.import_module(CHAPTERS[chapter]).PRESETS


def get(chapter: str, preset: str):
    table = presets(chapter)
    if preset not in table:
        raise ValueError(f"unknown preset {preset!r} for {chapter}; expected one of {sorted(table)}")
    return table[preset]()
