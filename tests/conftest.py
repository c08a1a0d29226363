"""Settings for the whole test session (both pytest-xdist workers and every subprocess a test starts).

* **XLA without its expensive optimisation passes** (``jax_disable_most_optimizations``: LLVM at level 0,
  no expensive passes). A test program runs for a few updates, so most of its time is compilation; at
  level 0 the networks and PPO compile in about half the time. The programs compute the same functions:
  tests that compare two paths bit for bit compare them under the same setting, and the learning tests
  keep their thresholds. Speed is measured in ``benchmarks/`` at full optimisation, never here.
  A test module that sets ``XLA_OPTIMISED = True`` keeps XLA's optimisation passes, with LLVM at level 1
  instead of XLA's default (``--xla_backend_optimization_level=1``, added to ``XLA_FLAGS`` here): MJX
  physics compiles barely faster at level 0 but runs about 14x slower (an excavator step of 16 worlds:
  9.5 s to compile at level 0 and 20 steps in 6.6 s; 17 s at the default level and 0.4 s; 12 s at level 1
  and 0.4 s). A single test marked ``@pytest.mark.xla_optimised`` does the same for what it compiles
  itself (its module fixtures keep the module's level): a learning test whose run, not its compilation,
  dominates (Brax physics at level 0 is slow too).
* **One persistent compilation cache per session**, shared by the workers: a program that several tests
  compile (the same PPO on the same env, a resumed run's chunk) compiles once. The master process empties
  it at the start, so every ``make test`` is timed from cold, as on a fresh clone.
"""

import os
import shutil
from pathlib import Path

_CACHE = Path(__file__).resolve().parent.parent / ".pytest_cache" / "jax-compilation-cache"

os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):  # the level of XLA_OPTIMISED programs
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=1").strip()


import pytest


def pytest_configure(config):
    if not hasattr(config, "workerinput"):  # the master (or a run without xdist): start from an empty cache
        shutil.rmtree(_CACHE, ignore_errors=True)
    import jax

    jax.config.update("jax_disable_most_optimizations", os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] == "1")
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))


@pytest.fixture(scope="module", autouse=True)
def _xla_optimisation_level(request):
    import jax

    default = os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] == "1"
    jax.config.update("jax_disable_most_optimizations",
                      default and not getattr(request.module, "XLA_OPTIMISED", False))
    yield
    jax.config.update("jax_disable_most_optimizations", default)


@pytest.fixture(autouse=True)
def _xla_optimised_for_marked_test(request):
    if request.node.get_closest_marker("xla_optimised") is None:
        yield
        return
    import jax

    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    yield
    jax.config.update("jax_disable_most_optimizations", before)
