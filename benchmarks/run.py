"""Run the benchmarks and write one JSON per benchmark to ``benchmarks/results/<name>_<device>.json``.

Usage: ``python -m benchmarks.run [NAME ...] [-- extra args for a single benchmark]``; ``make bench``
runs them all at their default (CPU-sized) settings. On the GPU machine see ``benchmarks/README.md``.
"""

from __future__ import annotations

import importlib
import sys

BENCHMARKS = {
    "ppo_vs_brax": "benchmarks.ppo_vs_brax",
    "excavator_throughput": "benchmarks.excavator_throughput",
    "reward_chapter": "benchmarks.reward_chapter",
    "dart_components": "benchmarks.dart_components",
    "stride_humanoid": "benchmarks.stride_humanoid",
    "profile_steps": "benchmarks.profile_steps",
    "scaling": "benchmarks.scaling",
}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1 :]
    names = argv or list(BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        print(f"unknown benchmark(s) {unknown}; available: {sorted(BENCHMARKS)}", file=sys.stderr)
        return 2
    for name in names:
        importlib.import_module(BENCHMARKS[name]).run(extra if len(names) == 1 else [])
    return 0


if __name__ == "__main__":
    sys.exit(main())
