"""jaxprior: learnable, discrete and adaptive priors for efficient reinforcement learning in JAX.

Implements the thesis "Efficient Reinforcement Learning using Improved Prior Modeling":
reward priors (ch. 2), the DART token world model (ch. 3) and the STRIDE growing skill codebook (ch. 4).
"""

from jaxprior.core.version import __version__

__all__ = ["__version__"]

