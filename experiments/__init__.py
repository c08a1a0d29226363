"""Named experiment presets (``cpu``: minutes on a 2-core laptop, and larger ones per chapter), and the one registry
of chapters.

``get(chapter, preset)`` returns a frozen config; the CLI applies ``key=value`` overrides on top. :data:`CHAPTERS` is
the only list of chapters: ``jaxprior.cli`` dispatches its commands from it and ``tests/test_layers.py`` reads the
chapter layers from it, so adding a chapter adds one :class:`Chapter` here.
"""

from __future__ import annotations

import dataclasses
import importlib


@dataclasses.dataclass(frozen=True)
class Chapter:
    """One chapter: ``jaxprior <command>`` runs ``jaxprior.<package>.cli.main`` with ``experiments.<command>``'s
    ``PRESETS``."""

    command: str
    package: str
    help: str

    @property
    def cli_module(self) -> str:
        return f"jaxprior.{self.package}.cli"

    @property
    def presets_module(self) -> str:
        return f"experiments.{self.command}"


#: command -> chapter, in the order ``jaxprior --help`` lists them.
CHAPTERS: dict[str, Chapter] = {c.command: c for c in (
    Chapter("ppo", "brax_ppo", "the core compiled PPO on Brax environments"),
    Chapter("reward", "reward", "thesis ch. 2: reward priors from expert demonstrations (excavator)"),
    Chapter("dart", "dart", "thesis ch. 3: DART token world model on Atari 100k and Crafter"),
    Chapter("stride", "stride", "thesis ch. 4: STRIDE growing skill codebook (humanoid)"),
)}


def presets(chapter: str) -> dict:
    if chapter not in CHAPTERS:
        raise ValueError(f"unknown chapter {chapter!r}; expected one of {sorted(CHAPTERS)}")
    return importlib.import_module(CHAPTERS[chapter].presets_module).PRESETS


def get(chapter: str, preset: str):
    table = presets(chapter)
    if preset not in table:
        raise ValueError(f"unknown preset {preset!r} for {chapter}; expected one of {sorted(table)}")
    return table[preset]()
