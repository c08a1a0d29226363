"""jaxprior: learnable, discrete and adaptive priors for efficient reinforcement learning in JAX.

Implements the thesis "Efficient Reinforcement Learning using Improved Prior Modeling":
reward priors (ch. 2), the DART token world model (ch. 3) and the STRIDE growing skill codebook (ch. 4).
"""

__version__ = "0.1.0"


def _cpu_dispatch_default() -> None:
    """Run CPU computations synchronously unless ``JAXPRIOR_CPU_ASYNC_DISPATCH=1``.

    On a 2-core machine jaxlib 0.10's asynchronous CPU dispatch deadlocked a STRIDE run: an executable
    running on an XLA pool thread waited (``BlockUntilReady``) for an input that a computation queued on the
    same, fully occupied pool was to produce (observed with gdb: every worker parked, 0 % CPU for 14 min).
    Synchronous dispatch runs each computation on the calling thread, which removes that wait; it costs
    the overlap of Python with device work, which matters little on a CPU. GPU/TPU dispatch is unaffected.
    """
    import os

    if os.environ.get("JAXPRIOR_CPU_ASYNC_DISPATCH", "0") != "1":
        import jax

        jax.config.update("jax_cpu_enable_async_dispatch", False)


_cpu_dispatch_default()
