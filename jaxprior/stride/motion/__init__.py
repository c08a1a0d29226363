"""Reference motion data of STRIDE (thesis ch. 4, §4.5.1): where the style discriminators' inputs come from.

* :mod:`jaxprior.stride.motion.motions`: the gait library, procedural kinematic clips of the eight behaviours
  (:class:`~jaxprior.stride.motion.motions.MotionClip`, :data:`~jaxprior.stride.motion.motions.BEHAVIOURS`,
  :func:`~jaxprior.stride.motion.motions.generate`, :func:`~jaxprior.stride.motion.motions.library`) and the
  closed-form arm solver (:data:`~jaxprior.stride.motion.motions.ARMS`).
* :mod:`jaxprior.stride.motion.bvh`: BVH motion files (parser, writer, skeleton forward kinematics) and their
  retargeting onto the Brax humanoid (:func:`~jaxprior.stride.motion.bvh.retarget`), yielding the same clips.
* :mod:`jaxprior.stride.motion.amp_obs`: the AMP observation features of a character state and the reference
  window sampler (:class:`~jaxprior.stride.motion.amp_obs.ReferenceSampler`) built from clips.
"""
