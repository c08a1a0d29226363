"""``jaxprior <command> ...``: the command line the Makefile and users call.

This module only dispatches: ``jaxprior <chapter> VERB ...`` hands the rest of the command line, with the
chapter's named presets from ``experiments/``, to ``jaxprior.<package>.cli.main(argv, presets)``; the chapters are
the one registry ``experiments.CHAPTERS``. Every chapter
reads configs with one grammar (:mod:`jaxprior.core.commands`): ``--preset NAME``, overrides as ``key=value``
words (positional or after ``--set``), ``--help-config``, ``--run-dir``, ``--resume``.

Commands: ``ppo`` (the core PPO on Brax), ``reward`` (thesis ch. 2), ``dart`` (ch. 3), ``stride`` (ch. 4),
``metrics`` (Atari 100k human-normalised metrics of a scores file) and ``demo``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pathlib
import sys
from typing import Optional, Sequence

from experiments import CHAPTERS


def chapter_cli(command: str):
    """The chapter's ``cli`` module (``VERBS`` and ``main(argv, presets)``)."""
    return importlib.import_module(CHAPTERS[command].cli_module)


def build_parser() -> argparse.ArgumentParser:
    from jaxprior.core import commands

    lines = []
    for command, chapter in CHAPTERS.items():
        lines.append(f"  {command:8s} {chapter.help}")
        module = chapter_cli(command)
        commands.register_runs(f"jaxprior {command}", module.runs_of)  # so a resume can name another command's run
        for verb, help_ in module.VERBS.items():
            lines.append(f"      {verb:16s} {help_}")
    lines.append(f"  {'metrics':8s} `jaxprior metrics atari SCORES.csv [--json] [--compare]`: Atari 100k metrics")
    lines.append(f"  {'demo':8s} every part end to end at its smallest honest size (report in --out)")
    from jaxprior.core.commands import ArgumentParser

    parser = ArgumentParser(
        prog="jaxprior", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Learnable, discrete, adaptive priors for RL in JAX.\n\ncommands and their verbs:\n" + "\n".join(lines)
        + "\n\n`jaxprior COMMAND --help` and `jaxprior COMMAND VERB --help` say more.")
    parser.add_argument("command", choices=[*CHAPTERS, "metrics", "demo"], metavar="COMMAND")
    parser.add_argument("rest", nargs=argparse.REMAINDER, help="the command's verb and arguments")
    return parser


def _demo(argv: Sequence[str]) -> int:
    from jaxprior.core import commands

    sections = ("core", "reward", "dart", "stride")
    p = commands.ArgumentParser(prog="jaxprior demo", description="every part end to end at its smallest honest size "
                                "(the core, then chapters 2, 3 and 4)")
    p.add_argument("--out", default="runs/demo", help="the demo's directory (default runs/demo): new or empty, "
                   "or one holding a demo with --resume / --force")
    p.add_argument("--resume", action="store_true", help="continue an interrupted demo in --out (finished sections "
                   "are kept, the interrupted one continues from its last checkpoint)")
    p.add_argument("--force", action="store_true", help="replace the earlier demo in --out (only a directory the "
                   "demo wrote: one holding its demo.json)")
    p.add_argument("--only", nargs="+", choices=sections, default=list(sections), metavar="SECTION",
                   help=f"run only these sections ({', '.join(sections)}; default: all)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    args = p.parse_args(list(argv))

    def run() -> int:
        from jaxprior.demo import run_demo

        return run_demo(pathlib.Path(args.out), show_progress=not args.no_progress, only=tuple(args.only),
                        resume=args.resume, force=args.force)

    return commands.run_verb("jaxprior demo", run)


_OFF = ("0", "off", "false", "no")


def use_compile_cache() -> Optional[str]:
    """Keep compiled XLA programs on disk between commands: JAX's persistent compilation cache.

    A chapter's programs take minutes to compile on a CPU (about 2 min per STRIDE behaviour, while its PPO
    iterations take seconds), and a rerun, a ``--resume`` or the next seed compiles the same programs again.
    The cache lives in ``$JAXPRIOR_COMPILE_CACHE`` (default ``$XDG_CACHE_HOME/jaxprior/xla``, else
    ``~/.cache/jaxprior/xla``); ``JAXPRIOR_COMPILE_CACHE=off`` turns this default off, and a ``JAX_COMPILATION_CACHE_DIR``
    already set (the user's, or the test suite's) is left alone.  Programs that compile in under a second are
    not stored.  Returns the directory in use, or None.
    """
    choice = os.environ.get("JAXPRIOR_COMPILE_CACHE", "")
    if choice.lower() in _OFF:
        return None
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = choice or os.path.join(base, "jaxprior", "xla")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = path
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
    if "jax" in sys.modules:  # imported before us (a Python caller): its config has read the environment already
        import jax

        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs",
                          float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
    return path


def main(argv: Optional[Sequence[str]] = None) -> int:
    use_compile_cache()
    try:  # argparse's --help (0) and usage errors (2, one line on stderr) are returned as the status
        status = _dispatch(sys.argv[1:] if argv is None else list(argv))
        sys.stdout.flush()  # a closed pipe shows here, not as "Exception ignored" at exit
        return status
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else 2
    except BrokenPipeError:  # `jaxprior ... | head`: the reader left; stop quietly, as a shell tool does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error when stdout is flushed
        return 141  # 128 + SIGPIPE


def _dispatch(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.command in CHAPTERS:
        import experiments

        return chapter_cli(args.command).main(args.rest, experiments.presets(args.command))
    if args.command == "metrics":
        from jaxprior.core import commands
        from jaxprior.metrics_cli import main as metrics_main

        return commands.run_verb("jaxprior metrics", lambda: metrics_main(args.rest))
    return _demo(args.rest)


if __name__ == "__main__":
    raise SystemExit(main())
