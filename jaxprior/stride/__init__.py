"""STRIDE (thesis ch. 4): reference motions (:mod:`jaxprior.stride.motion`), the AMP hook, the growing skill
codebook policy, the continual curriculum and adaptation, codeword surgery and analyses.

The pipeline as functions of a config is :mod:`jaxprior.stride.experiment`; the ``jaxprior stride`` verbs are
:mod:`jaxprior.stride.cli`.
"""
