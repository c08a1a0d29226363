"""benchmarks/profile_trace.py: device time by named scope from a real JAX profiler trace (CPU here)."""

import jax
import jax.numpy as jnp
import pytest

from benchmarks import profile_trace


def test_op_names_and_scope_keys():
    def f(x):
        with jax.named_scope("alpha"):
            y = jnp.sin(x) @ x
        with jax.named_scope("beta"):
            with jax.named_scope("gamma"):
                z = jnp.tanh(y) * 3.0
        return z

    text = jax.jit(f).lower(jnp.ones((64, 64))).compile().as_text()
    module, table = profile_trace.op_names(text)
    assert module.startswith("jit_f")
    names = set(table.values())
    assert any("/alpha/" in n for n in names) and any("/beta/gamma/" in n for n in names)
    assert profile_trace._scope_key("jit(f)/while/body/beta/gamma/tanh", ("alpha", "gamma", "beta")) == "beta/gamma"
    assert profile_trace._scope_key("jit(f)/add", ("alpha",)) == "(other)"


def test_profile_attributes_device_time_to_scopes(tmp_path):
    def f(x):
        with jax.named_scope("big"):
            for _ in range(4):
                x = jnp.tanh(x @ x)
        with jax.named_scope("small"):
            y = x.sum()
        return y

    x = jax.random.normal(jax.random.PRNGKey(0), (256, 256))
    compiled = jax.jit(f).lower(x).compile()
    s = profile_trace.profile("t", compiled, lambda: jax.block_until_ready(compiled(x)), 2, str(tmp_path), ("big", "small"))
    assert s["wall_s_per_call"] > 0 and s["device_busy_s_per_call"] > 0 and s["ops_per_call"] >= 1
    scopes = s["scopes_s_per_call"]
    # XLA may fuse both scopes into one op (named after its root): at least one known scope gets the time
    assert set(scopes) & {"big", "small"} and all(v > 0 for v in scopes.values())
    assert sum(scopes.values()) == pytest.approx(s["device_busy_s_per_call"])
    assert sum(s["scope_share"].values()) == pytest.approx(1.0)
    assert not (tmp_path / "trace_t").exists()  # removed unless keep_trace


def test_loops_are_not_counted_twice(tmp_path):
    """A loop's own event spans its body's events on the CPU; only the body ops may count, so the device-busy
    time of a sequential loop stays within the wall time times the threads XLA may use."""
    import os

    def f(x):
        with jax.named_scope("loop"):
            x = jax.lax.fori_loop(0, 20, lambda i, y: jnp.tanh(y @ y) * 0.5, x)
        return x.sum()

    x = jax.random.normal(jax.random.PRNGKey(1), (128, 128))
    compiled = jax.jit(f).lower(x).compile()
    s = profile_trace.profile("loop", compiled, lambda: jax.block_until_ready(compiled(x)), 3, str(tmp_path), ("loop",))
    assert s["ops_per_call"] >= 20  # the body's ops, once per iteration
    assert s["device_busy_s_per_call"] <= 1.05 * s["wall_s_per_call"] * (os.cpu_count() or 1) + 2e-4, s
    assert not any(k.startswith("while") for k in s["top_kernels_s_per_call"])
