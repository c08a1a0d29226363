"""What every ``jaxprior <chapter> <verb>`` command line shares: one grammar, one error path.

Each chapter's ``cli.py`` has ``main(argv, presets) -> int``. The top-level :mod:`jaxprior.cli` hands it the
chapter's named presets from ``experiments/`` (a chapter never imports ``experiments``), and the chapter builds
its parser with :func:`verb_parser` and, for verbs that train, :func:`add_run_args`. So every verb that takes a
config reads it the same way:

* ``--preset NAME`` (``jaxprior <chapter> presets`` lists them, one line each);
* overrides as ``key=value`` words, positional or after ``--set`` (both forms, anywhere, as often as wanted);
* ``--help-config`` prints every key of the (overridden) preset with its doc and exits, needing nothing else;
* ``--run-dir``, ``--resume``, ``--resume-step N`` (resume from checkpoint ``N`` instead of the newest; implies
  ``--resume``), ``--no-progress``, ``--json``; :func:`resume_of` turns the two resume options into the
  ``resume=``/``resume_step=`` arguments of every chapter's run function (checked by
  :func:`jaxprior.core.driver.open_run`).

:func:`run_verb` is the one error path: a bad input prints one line (``jaxprior <chapter> <verb>: what was
wrong``) and returns 2 with no traceback; a diverged run returns 3 and a Ctrl-C 130, each with one line.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable, Mapping, Optional, Sequence

from jaxprior.core import config as cfglib
from jaxprior.core.checkpoint import CheckpointError

#: name -> zero-argument factory returning a config; its docstring's first line describes it.
Presets = Mapping[str, Callable[[], Any]]


class UsageError(ValueError):
    """A command-line input that cannot be used; the message says what was expected."""


def verb_parser(prog: str, description: str, verbs: Mapping[str, str]) -> tuple[argparse.ArgumentParser, Any]:
    """A parser for ``prog VERB ...`` whose ``--help`` lists every verb with its one-line help.

    Returns ``(parser, subparsers)``; add each verb with ``subparsers.add_parser(name, help=verbs[name], ...)``.
    """
    listing = "\n".join(f"  {name:16s} {text}" for name, text in verbs.items())
    parser = argparse.ArgumentParser(prog=prog, description=f"{description}\n\nverbs:\n{listing}",
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    return parser, sub


def add_run_args(p: argparse.ArgumentParser, presets: Presets, *, default_preset: str = "cpu",
                 default_run_dir: Optional[str] = None, run_dir: bool = True) -> None:
    """The arguments of a verb that runs a config: preset, overrides, run directory, resume, output switches."""
    names = ", ".join(sorted(presets))
    p.add_argument("--preset", default=default_preset, metavar="NAME",
                   help=f"named preset from experiments/ ({names}; default {default_preset})")
    if run_dir:
        p.add_argument("--run-dir", default=default_run_dir, help="output directory (metrics, checkpoints, report)" +
                       (f"; default {default_run_dir}" if default_run_dir else ""))
        p.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its newest checkpoint")
        p.add_argument("--resume-step", type=int, default=None, metavar="N",
                       help="continue from checkpoint N instead of the newest (implies --resume; the checkpoints and "
                            "metrics after N are discarded); with several sub-runs, each one holding checkpoint N")
    p.add_argument("--set", dest="set_overrides", nargs="+", action="extend", default=[], metavar="key=value",
                   help="config overrides (same as the positional key=value words)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. ppo.num_envs=128")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    p.add_argument("--help-config", action="store_true", help="print every config key with its doc and exit")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line at the end")


def overrides_of(args: argparse.Namespace) -> list[str]:
    """Every ``key=value`` of a parsed verb, positional and ``--set`` ones, in the order given per kind."""
    return list(getattr(args, "overrides", []) or []) + list(getattr(args, "set_overrides", []) or [])


def resume_of(args: argparse.Namespace) -> dict:
    """``{"resume": bool, "resume_step": N or None}`` from ``--resume`` / ``--resume-step N`` (which implies
    ``--resume``), as keyword arguments for a chapter's run function."""
    step = getattr(args, "resume_step", None)
    return {"resume": bool(getattr(args, "resume", False)) or step is not None, "resume_step": step}


def load_config(args: argparse.Namespace, presets: Presets, extra: Sequence[str] = ()) -> Any:
    """The preset named by ``args.preset`` with ``extra`` and the parsed overrides applied.

    Raises :class:`~jaxprior.core.config.ConfigError` for an unknown preset or a bad override.
    """
    if args.preset not in presets:
        raise cfglib.ConfigError(f"unknown preset {args.preset!r}; expected one of {sorted(presets)}")
    return cfglib.override(presets[args.preset](), list(extra) + overrides_of(args))


def help_config(args: argparse.Namespace, cfg: Any) -> bool:
    """Print the config's keys and docs when ``--help-config`` was given; returns whether it was."""
    if getattr(args, "help_config", False):
        print(cfglib.describe(cfg))
        return True
    return False


def require_run_dir(args: argparse.Namespace) -> str:
    if not getattr(args, "run_dir", None):
        raise UsageError("--run-dir is required: the directory for the run's metrics, checkpoints and report")
    return args.run_dir


def list_presets(presets: Presets) -> int:
    """``jaxprior <chapter> presets``: one line per preset (its factory's first docstring line)."""
    for name, factory in sorted(presets.items()):
        doc = (factory.__doc__ or "").strip().split("\n")[0]
        print(f"{name:14s} {doc}")
    return 0


#: Errors that are the user's input, printed as one line with exit status 2.
INPUT_ERRORS: tuple = (cfglib.ConfigError, CheckpointError, UsageError, ValueError, FileExistsError,
                       FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError, UnicodeDecodeError)


def run_verb(prog: str, fn: Callable[[], int]) -> int:
    """Call ``fn()``; turn an input error, a diverged run and a Ctrl-C into one line on stderr and a status."""
    from jaxprior.core.driver import Interrupted, NonFiniteError

    try:
        return fn()
    except NonFiniteError as e:
        print(f"{prog}: training diverged: {e}", file=sys.stderr)
        return 3
    except Interrupted as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except UnicodeDecodeError as e:
        print(f"{prog}: a file is not text (UTF-8) where text was expected: {e.reason} at byte {e.start}",
              file=sys.stderr)
        return 2
    except INPUT_ERRORS as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
