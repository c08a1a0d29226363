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
  :func:`jaxprior.core.driver.open_run`). A resume starts from the run's saved config, not from the preset, and
  the resume line's ``key=value`` words apply on top (:func:`load_config`); a saved config of another command is
  named in one line (:func:`register_runs`).

:func:`run_verb` is the one error path: a bad input prints one line (``jaxprior <chapter> <verb>: what was
wrong``) and returns 2 with no traceback; a diverged run returns 3 and a Ctrl-C 130, each with one line. A
malformed command line is one line too (:class:`ArgumentParser`). An existing output file is overwritten only
with ``--force`` (:func:`refuse_overwrite`), and a refused call leaves the files it was given as they were
(``tests/test_bad_input.py``).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
from typing import Any, Callable, Mapping, Optional, Sequence

from jaxprior.core import config as cfglib
from jaxprior.core.checkpoint import CheckpointError

#: name -> zero-argument factory returning a config; its docstring's first line describes it.
Presets = Mapping[str, Callable[[], Any]]


class UsageError(ValueError):
    """A command-line input that cannot be used; the message says what was expected."""


class ArgumentParser(argparse.ArgumentParser):
    """argparse, but a malformed command line is one line on stderr (``PROG: what was wrong; see PROG --help``)
    and exit status 2, like every other bad input (argparse itself prints the whole usage first). Sub-parsers
    made with ``add_subparsers().add_parser`` are of this class too."""

    def error(self, message: str):  # noqa: D401 - argparse's hook
        print(f"{self.prog}: {one_line(message)}; see `{self.prog} --help`", file=sys.stderr)
        raise SystemExit(2)


def verb_parser(prog: str, description: str, verbs: Mapping[str, str]) -> tuple[argparse.ArgumentParser, Any]:
    """A parser for ``prog VERB ...`` whose ``--help`` lists every verb with its one-line help.

    Returns ``(parser, subparsers)``; add each verb with ``subparsers.add_parser(name, help=verbs[name], ...)``.
    """
    listing = "\n".join(f"  {name:16s} {text}" for name, text in verbs.items())
    parser = ArgumentParser(prog=prog, description=f"{description}\n\nverbs:\n{listing}",
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    return parser, sub


def _example_override(presets: Presets, preset: str) -> str:
    """A ``key=value`` of this verb's own config (its first dotted numeric key at the default preset's value)."""
    if preset in presets:
        for key, value in cfglib.flatten(cfglib.to_dict(presets[preset]())).items():
            if "." in key and isinstance(value, (int, float)) and not isinstance(value, bool):
                return f"{key}={value}"
    return "key=value"


def add_run_args(p: argparse.ArgumentParser, presets: Presets, *, default_preset: str = "cpu",
                 default_run_dir: Optional[str] = None, run_dir: bool = True) -> None:
    """The arguments of a verb that runs a config: preset, overrides, run directory, resume, output switches."""
    names = ", ".join(sorted(presets))
    p.add_argument("--preset", default=default_preset, metavar="NAME",
                   help=f"named preset from experiments/ ({names}; default {default_preset}); a --resume continues "
                        "from the run's saved config instead, with the key=value words on top")
    if run_dir:
        p.add_argument("--run-dir", default=default_run_dir, help="output directory (metrics, checkpoints, report)" +
                       (f"; default {default_run_dir}" if default_run_dir else ""))
        p.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its newest checkpoint")
        p.add_argument("--resume-step", type=int, default=None, metavar="N",
                       help="continue from checkpoint N instead of the newest (implies --resume; the checkpoints and "
                            "metrics after N are discarded); with several sub-runs, each one holding checkpoint N")
    p.add_argument("--set", dest="set_overrides", nargs="+", action="extend", default=[], metavar="key=value",
                   help="config overrides (same as the positional key=value words)")
    p.add_argument("overrides", nargs="*", metavar="key=value",
                   help=f"config overrides, e.g. {_example_override(presets, default_preset)}")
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


def load_config(args: argparse.Namespace, presets: Presets, extra: Sequence[str] = (),
                saved: Optional[Mapping[str, Any]] = None) -> Any:
    """The preset named by ``args.preset`` with ``extra`` and the parsed overrides applied.

    ``saved`` is the config a resumed run saved (e.g. :func:`jaxprior.core.driver.saved_config`; ``None`` for a new
    run): the config then starts from it instead of the preset, so the resume line needs no override of the first
    one (``seed=3``), and ``extra`` and the overrides apply on top; the run driver then refuses those that change
    more than the config's budget and inert keys (:func:`jaxprior.core.config.compatible`). A ``saved`` config that
    is not of the preset's class is another command's run: :class:`UsageError` names that command (:func:`run_of`).

    Raises :class:`~jaxprior.core.config.ConfigError` for an unknown preset or a bad override.
    """
    if args.preset not in presets:
        raise cfglib.ConfigError(f"unknown preset {args.preset!r}; expected one of {sorted(presets)}")
    words = overrides_of(args)
    for word in words:
        key, eq, _ = word.partition("=")
        if not eq or not all(part.isidentifier() for part in key.strip().split(".")):
            raise cfglib.ConfigError(f"override {word!r}: expected key=value with a dotted key "
                                     "(--help-config lists the keys)")
    base = presets[args.preset]()
    if saved is not None:
        try:
            base = cfglib.from_dict(type(base), saved)
        except cfglib.ConfigError:
            other = run_of(saved)
            which = f"a run of `{other}`" if other else f"a run whose config is not a {type(base).__name__}"
            raise UsageError(f"--run-dir {getattr(args, 'run_dir', None)} holds {which}, another command; "
                             "choose another --run-dir") from None
    return cfglib.override(base, list(extra) + words)


#: ``[(command, recognise)]``: ``recognise(saved_config) -> verb or None`` of every chapter (:func:`register_runs`).
_RUN_KINDS: list[tuple[str, Callable[[Mapping[str, Any]], Optional[str]]]] = []


def register_runs(command: str, recognise: Callable[[Mapping[str, Any]], Optional[str]]) -> None:
    """Let :func:`run_of` name ``command``'s runs: ``recognise(saved config dict)`` returns the verb that saved it,
    or ``None``. The top-level :mod:`jaxprior.cli` registers every chapter's ``runs_of`` (core imports no chapter)."""
    if all(c != command for c, _ in _RUN_KINDS):
        _RUN_KINDS.append((command, recognise))


def run_of(saved: Mapping[str, Any]) -> Optional[str]:
    """``"jaxprior ppo train"``: the command whose run saved the config ``saved``, or ``None`` when no registered
    chapter recognises it."""
    for command, recognise in _RUN_KINDS:
        try:
            verb = recognise(saved)
        except Exception:  # noqa: BLE001 - a recogniser that cannot read the config does not recognise it
            verb = None
        if verb:
            return f"{command} {verb}"
    return None


def fits(cls: type, saved: Any) -> bool:
    """Whether the dict ``saved`` is a config of class ``cls`` (a helper for a chapter's ``runs_of``)."""
    try:
        cfglib.from_dict(cls, saved)
    except (cfglib.ConfigError, TypeError, AttributeError):
        return False
    return True


def help_config(args: argparse.Namespace, cfg: Any) -> bool:
    """Print the config's keys and docs when ``--help-config`` was given; returns whether it was."""
    if getattr(args, "help_config", False):
        print(cfglib.describe(cfg))
        return True
    return False


def require_run_dir(args: argparse.Namespace, reusable: Sequence[str] = ()) -> str:
    """``args.run_dir``; refuses a missing option, a path that exists but is not a directory and, for a new run
    (no ``--resume``), a directory that holds anything but its ``reusable`` entries (inputs the verb reads
    there, such as ``reward train``'s ``dataset/``): an earlier run of this verb, another command's run or any
    other file. A new run so never writes among files it did not make."""
    if not getattr(args, "run_dir", None):
        raise UsageError("--run-dir is required: the directory for the run's metrics, checkpoints and report")
    check_out_dir("--run-dir", args.run_dir)
    path = pathlib.Path(args.run_dir)
    if not resume_of(args)["resume"] and path.is_dir():
        there = sorted(entry.name for entry in path.iterdir() if entry.name not in reusable)
        if there:
            shown = ", ".join(there[:4]) + (f" and {len(there) - 4} more" if len(there) > 4 else "")
            besides = f" (it may hold {', '.join(reusable)})" if reusable else ""
            raise UsageError(f"--run-dir {path} already holds {shown}; choose another --run-dir, new or empty"
                             f"{besides}, or pass --resume to continue a run of this command there")
    return args.run_dir


def check_out_dir(option: str, path: Any) -> None:
    """Refuse (:class:`UsageError`) an output directory ``path`` that exists as something else than a directory."""
    p = pathlib.Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{option} {p} is a file; expected a directory (or a path that does not exist yet)")


def list_presets(presets: Presets) -> int:
    """``jaxprior <chapter> presets``: one line per preset (its factory's first docstring line)."""
    for name, factory in sorted(presets.items()):
        doc = (factory.__doc__ or "").strip().split("\n")[0].replace("``", "")  # no reST literals on a terminal
        print(f"{name:14s} {doc}")
    return 0


#: Errors that are the user's input, printed as one line with exit status 2.
INPUT_ERRORS: tuple = (cfglib.ConfigError, CheckpointError, UsageError, ValueError, FileExistsError,
                       FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError, UnicodeDecodeError)


def refuse_overwrite(paths: Sequence[Any], force: bool, option: str = "--out") -> None:
    """An existing output file is overwritten only with ``--force``: refuse (:class:`UsageError`) otherwise."""
    existing = [str(p) for p in paths if pathlib.Path(p).exists()]
    if existing and not force:
        raise UsageError(f"{', '.join(existing)} already exists; pass --force to overwrite it, or choose another "
                         f"{option}")


def one_line(text: str) -> str:
    """A message as one line: a multi-line message's lines (an error listing keys or leaves) joined by "; "."""
    lines = [line.strip() for line in str(text).splitlines() if line.strip()]
    out = lines[0] if lines else ""
    for line in lines[1:]:
        out += (" " if out.endswith(":") else "; ") + line
    return out


def describe_os_error(e: OSError) -> str:
    """``PATH: what is wrong`` for an OS error on a path (``[Errno 17] File exists: 'x'`` says neither)."""
    expected = {FileExistsError: "expected a path that does not exist yet, or a directory",
                FileNotFoundError: "expected an existing path", IsADirectoryError: "expected a file",
                NotADirectoryError: "expected a directory", PermissionError: "expected a path it may read and write"}
    if e.filename is None:
        return str(e)
    what = (e.strerror or type(e).__name__).lower()
    if isinstance(e, FileExistsError) and os.path.isfile(e.filename):
        what, hint = "is a file", "expected a directory"
    else:
        hint = next((v for k, v in expected.items() if isinstance(e, k)), "")
    return f"{e.filename}: {what}" + (f"; {hint}" if hint else "")


def run_verb(prog: str, fn: Callable[[], int]) -> int:
    """Call ``fn()``; turn an input error, a diverged run and a Ctrl-C into one line on stderr and a status.

    First starts ``jax.distributed`` when the multi-host settings are in the environment
    (:func:`jaxprior.core.parallel.initialize_distributed`; nothing happens on one host)."""
    from jaxprior.core import parallel
    from jaxprior.core.driver import Interrupted, NonFiniteError

    try:
        parallel.initialize_distributed()
        return fn()
    except NonFiniteError as e:
        print(f"{prog}: training diverged: {one_line(e)}", file=sys.stderr)
        return 3
    except Interrupted as e:
        print(f"{prog}: {one_line(e)}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except UnicodeDecodeError as e:
        print(f"{prog}: a file is not text (UTF-8) where text was expected: {e.reason} at byte {e.start}",
              file=sys.stderr)
        return 2
    except OSError as e:
        if not isinstance(e, INPUT_ERRORS):
            raise
        print(f"{prog}: {one_line(describe_os_error(e))}", file=sys.stderr)
        return 2
    except INPUT_ERRORS as e:
        print(f"{prog}: {one_line(e)}", file=sys.stderr)
        return 2
