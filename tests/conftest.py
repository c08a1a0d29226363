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
* **XLA's older CPU fusion code generator** (``--xla_cpu_use_fusion_emitters=false``, added to ``XLA_FLAGS``
  here for every program): it compiles the same programs in about two thirds of the time (an excavator step of
  16 worlds in 22 s against 30-43 s on one core; the DART tokenizer and STRIDE policy files in 91 s against
  118 s) and runs them 1.0-1.7x slower (one core, noisy). It rounds some fusions differently: the one test
  that then failed (a run cut short mid-chunk and resumed is bit-identical to the uninterrupted one; it
  differed by <= 1e-9) claims a property of the default code generator, so it runs under that one: a test
  marked ``@pytest.mark.default_codegen`` runs in a subprocess pytest with ``--xla_cpu_use_fusion_emitters=true``.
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
for _flag, _value in (("xla_backend_optimization_level", "1"),  # the LLVM level of XLA_OPTIMISED programs
                      ("xla_cpu_use_fusion_emitters", "false")):  # XLA's older fusion code generator
    if _flag not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --{_flag}={_value}").strip()


import pytest


_DEFAULT_CODEGEN = "JAXPRIOR_TEST_DEFAULT_CODEGEN"  # set in the subprocess that runs a default_codegen test


def pytest_configure(config):
    if not hasattr(config, "workerinput") and not os.environ.get(_DEFAULT_CODEGEN):
        # the master (or a run without xdist): start from an empty cache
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


def pytest_pyfunc_call(pyfuncitem):
    """A test marked ``default_codegen`` runs in a subprocess pytest with XLA's default CPU fusion emitters."""
    if pyfuncitem.get_closest_marker("default_codegen") is None or os.environ.get(_DEFAULT_CODEGEN):
        return None  # run it here, as usual
    import subprocess
    import sys

    flags = os.environ["XLA_FLAGS"].replace("--xla_cpu_use_fusion_emitters=false", "")
    env = dict(os.environ, XLA_FLAGS=(flags + " --xla_cpu_use_fusion_emitters=true").strip(), **{_DEFAULT_CODEGEN: "1"})
    env.pop("PYTEST_XDIST_WORKER", None)
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
                           pyfuncitem.nodeid], cwd=pyfuncitem.config.rootpath, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.fail(f"{pyfuncitem.nodeid} failed under XLA's default fusion emitters (subprocess):\n"
                    f"{proc.stdout[-6000:]}{proc.stderr[-2000:]}", pytrace=False)
    return True
