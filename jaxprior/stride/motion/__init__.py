"""Reference motion data of STRIDE (thesis ch. 4, §4.5.1): where the style discriminators' inputs come from.

* :mod:`jaxprior.stride.motion.clip`: the clip type (:class:`~jaxprior.stride.motion.clip.MotionClip`, built,
  resampled and moved by its functions).
* :mod:`jaxprior.stride.motion.gaits`: the gait table, the eight behaviours
  (:data:`~jaxprior.stride.motion.gaits.BEHAVIOURS`) and one set of gait parameters each
  (:data:`~jaxprior.stride.motion.gaits.GAITS`).
* :mod:`jaxprior.stride.motion.motions`: synthesis of the procedural kinematic clips
  (:func:`~jaxprior.stride.motion.motions.generate`, :func:`~jaxprior.stride.motion.motions.library`) and the
  closed-form arm solver (:data:`~jaxprior.stride.motion.motions.ARMS`).
* :mod:`jaxprior.stride.motion.bvh`: BVH motion files (parser, writer, skeleton forward kinematics).
* :mod:`jaxprior.stride.motion.retarget`: their retargeting onto the Brax humanoid
  (:func:`~jaxprior.stride.motion.retarget.retarget`), yielding the same clips.
* :mod:`jaxprior.stride.motion.amp_obs`: the AMP observation features of a character state and the reference
  window sampler (:class:`~jaxprior.stride.motion.amp_obs.ReferenceSampler`) built from clips.
"""
