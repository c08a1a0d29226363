"""Rotation helpers shared by the humanoid layer, the gait generator, BVH retargeting and AMP features.

Conventions (those of MuJoCo, so that values can go straight into ``qpos``):

* quaternions are ``(w, x, y, z)``, unit norm, Hamilton product; ``quat_rotate(q, v) = q v q*``;
* a rotation matrix ``R`` maps body coordinates to world coordinates (its columns are the body axes);
* Euler angles are *intrinsic*: ``euler_to_mat((a, b, c), "ZYX") = R_z(a) @ R_y(b) @ R_x(c)``, which is how
  BVH channels are read (the channel listed first is the outermost rotation);
* the *heading* of a body is the yaw of its local ``+x`` axis projected on the ground plane (Z up).

Every function broadcasts over leading axes and is written once for two array modules: given only NumPy
inputs it computes in NumPy (float64; offline tools such as the gait generator and the BVH retargeter,
which would otherwise pay an XLA compile per op and shape), and given any JAX array or tracer it computes
in ``jax.numpy`` (inside ``jit``/``vmap``, e.g. the AMP observation on the training hot path).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_EPS = 1e-9


def array_module(*xs):
    """``jax.numpy`` if any argument is a JAX array (or tracer), else ``numpy``."""
    return jnp if any(isinstance(x, jax.Array) for x in xs) else np


AXIS_VECTORS = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def normalize(v, axis: int = -1):
    """``v / |v|`` along ``axis`` (a zero vector stays zero)."""
    xp = array_module(v)
    v = xp.asarray(v)
    n = xp.linalg.norm(v, axis=axis, keepdims=True)
    return v / xp.maximum(n, _EPS)


def quat_normalize(q):
    """Unit quaternion with a non-negative ``w`` (the canonical one of the pair ``±q``)."""
    xp = array_module(q)
    q = normalize(q)
    return xp.where(q[..., :1] < 0, -q, q)


def quat_conj(q):
    """Conjugate (= inverse for unit quaternions)."""
    xp = array_module(q)
    q = xp.asarray(q)
    return q * xp.asarray([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_mul(a, b):
    """Hamilton product ``a ⊗ b`` (apply ``b`` first, then ``a``)."""
    xp = array_module(a, b)
    a, b = xp.asarray(a), xp.asarray(b)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return xp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_rotate(q, v):
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``."""
    xp = array_module(q, v)
    q, v = xp.asarray(q), xp.asarray(v)
    w, u = q[..., :1], q[..., 1:]
    u, v = xp.broadcast_arrays(u, v)
    t = 2.0 * xp.cross(u, v)
    return v + w * t + xp.cross(u, t)


def quat_from_axis_angle(axis, angle):
    """Quaternion of a rotation by ``angle`` (rad) about ``axis`` (normalised here)."""
    xp = array_module(axis, angle)
    axis = normalize(xp.asarray(axis))
    half = 0.5 * xp.asarray(angle)[..., None]
    return xp.concatenate([xp.cos(half) * xp.ones_like(axis[..., :1]), xp.sin(half) * axis], axis=-1)


def quat_to_mat(q):
    """Rotation matrix ``(..., 3, 3)`` of unit quaternions ``(..., 4)``."""
    xp = array_module(q)
    q = normalize(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return xp.stack(
        [
            xp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            xp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            xp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def mat_to_quat(m):
    """Unit quaternion (``w >= 0``) of rotation matrices ``(..., 3, 3)``.

    Shepperd's method: of the four algebraically equal formulas, the one with the largest pivot
    (``1 + tr``, ``1 + 2 m_xx - tr``, ...) is used, which keeps the division well conditioned.
    """
    xp = array_module(m)
    m = xp.asarray(m)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    pivots = xp.stack([1 + tr, 1 + 2 * m00 - tr, 1 + 2 * m11 - tr, 1 + 2 * m22 - tr], -1)
    r = xp.sqrt(xp.maximum(pivots, _EPS))
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s01, s02, s12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    cands = xp.stack(
        [
            xp.stack([r[..., 0], d21 / r[..., 0], d02 / r[..., 0], d10 / r[..., 0]], -1),
            xp.stack([d21 / r[..., 1], r[..., 1], s01 / r[..., 1], s02 / r[..., 1]], -1),
            xp.stack([d02 / r[..., 2], s01 / r[..., 2], r[..., 2], s12 / r[..., 2]], -1),
            xp.stack([d10 / r[..., 3], s02 / r[..., 3], s12 / r[..., 3], r[..., 3]], -1),
        ],
        axis=-2,
    )
    best = xp.argmax(pivots, axis=-1)
    q = xp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(q)


def quat_log(q):
    """Rotation vector (axis × angle, angle in ``[0, π]``) of unit quaternions."""
    xp = array_module(q)
    q = quat_normalize(q)
    w, v = q[..., 0], q[..., 1:]
    s = xp.linalg.norm(v, axis=-1)
    angle = 2.0 * xp.arctan2(s, w)
    # angle / s -> 2 as s -> 0 (first-order expansion), avoiding 0/0.
    scale = xp.where(s > 1e-7, angle / xp.maximum(s, 1e-12), 2.0)
    return v * scale[..., None]


def quat_exp(rotvec):
    """Unit quaternion of a rotation vector (inverse of :func:`quat_log`)."""
    xp = array_module(rotvec)
    rotvec = xp.asarray(rotvec)
    angle = xp.linalg.norm(rotvec, axis=-1)
    half = 0.5 * angle
    # sin(half) / angle -> 0.5 as angle -> 0.
    k = xp.where(angle > 1e-7, xp.sin(half) / xp.maximum(angle, 1e-12), 0.5)
    return xp.concatenate([xp.cos(half)[..., None], rotvec * k[..., None]], axis=-1)


def quat_slerp(a, b, t):
    """Spherical interpolation from ``a`` (t=0) to ``b`` (t=1) along the shorter arc."""
    xp = array_module(a, b, t)
    a, b = xp.asarray(a), xp.asarray(b)
    dot = xp.sum(a * b, axis=-1, keepdims=True)
    b = xp.where(dot < 0, -b, b)
    delta = quat_mul(quat_conj(a), b)
    return quat_normalize(quat_mul(a, quat_exp(xp.asarray(t)[..., None] * quat_log(delta))))


def axis_angle_mat(axis, angle):
    """Rotation matrix about a (normalised) ``axis`` by ``angle`` (Rodrigues' formula)."""
    return quat_to_mat(quat_from_axis_angle(axis, angle))


def euler_to_mat(angles, order: str):
    """Intrinsic Euler rotation ``R_{order[0]}(a0) @ R_{order[1]}(a1) @ ...`` (radians).

    ``order`` is a string over ``xyz`` (case-insensitive, any length, repeats allowed), e.g. ``"ZYX"``
    for the BVH channel list ``Zrotation Yrotation Xrotation``.
    """
    xp = array_module(angles)
    angles = xp.asarray(angles)
    order = order.lower()
    if angles.shape[-1] != len(order) or any(c not in AXIS_VECTORS for c in order):
        raise ValueError(
            f"euler_to_mat: order {order!r} must be letters of 'xyz', one per angle; got {angles.shape[-1]} angles"
        )
    out = xp.broadcast_to(xp.eye(3, dtype=angles.dtype), angles.shape[:-1] + (3, 3))
    for i, c in enumerate(order):
        out = out @ axis_angle_mat(xp.asarray(AXIS_VECTORS[c], dtype=angles.dtype), angles[..., i])
    return out


def mat_to_euler(m, order: str):
    """Angles ``(a, b, c)`` with ``euler_to_mat((a, b, c), order) == m`` for a Tait–Bryan ``order``.

    ``order`` is a permutation of ``xyz`` (e.g. ``"ZYX"``); the middle angle is in ``[-π/2, π/2]``.
    Closed form: with axis indices ``(i, j, k)`` and parity ``e = ±1`` of the permutation,
    ``b = asin(e m_ik)``, ``a = atan2(-e m_jk, m_kk)``, ``c = atan2(-e m_ij, m_ii)``.
    """
    order = order.lower()
    if sorted(order) != ["x", "y", "z"]:
        raise ValueError(f"mat_to_euler: order must be a permutation of 'xyz', got {order!r}")
    i, j, k = ("xyz".index(c) for c in order)
    e = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    xp = array_module(m)
    m = xp.asarray(m)
    b = xp.arcsin(xp.clip(e * m[..., i, k], -1.0, 1.0))
    a = xp.arctan2(-e * m[..., j, k], m[..., k, k])
    c = xp.arctan2(-e * m[..., i, j], m[..., i, i])
    return xp.stack([a, b, c], axis=-1)


def heading_angle(q):
    """Yaw (rad) of the body's local ``+x`` axis projected on the ground (Z-up world)."""
    xp = array_module(q)
    fwd = quat_rotate(q, xp.asarray([1.0, 0.0, 0.0]))
    return xp.arctan2(fwd[..., 1], fwd[..., 0])


def quat_from_yaw(yaw):
    """Quaternion of a rotation about world ``+z`` by ``yaw``."""
    xp = array_module(yaw)
    yaw = xp.asarray(yaw)
    zeros = xp.zeros_like(yaw)
    return xp.stack([xp.cos(0.5 * yaw), zeros, zeros, xp.sin(0.5 * yaw)], axis=-1)


def heading_quat_inv(q):
    """Inverse of the heading rotation of ``q``: maps world vectors into the heading frame."""
    return quat_from_yaw(-heading_angle(q))


def tan_norm(q):
    """6-D rotation feature: the body's ``+x`` (tangent) and ``+z`` (normal) axes in its parent frame.

    Continuous in the rotation, unlike Euler angles or the quaternion sign (Peng et al. 2021, AMP §6).
    """
    xp = array_module(q)
    m = quat_to_mat(q)
    return xp.concatenate([m[..., :, 0], m[..., :, 2]], axis=-1)


def angular_velocity(quats, dt: float):
    """World-frame angular velocity of a quaternion track ``(T, 4)`` by finite differences.

    Central differences inside (``log(q_{t+1} q_{t-1}^*) / 2dt``), one-sided at both ends; a single
    frame has zero velocity.
    """
    xp = array_module(quats)
    quats = xp.asarray(quats)
    n = quats.shape[0]
    if n < 2:
        return xp.zeros(quats.shape[:-1] + (3,), quats.dtype)
    nxt = xp.concatenate([quats[1:], quats[-1:]], axis=0)
    prv = xp.concatenate([quats[:1], quats[:-1]], axis=0)
    span = xp.concatenate([xp.full((1,), dt), xp.full((n - 2,), 2.0 * dt), xp.full((1,), dt)]).astype(quats.dtype)
    return quat_log(quat_mul(nxt, quat_conj(prv))) / span[:, None]


def finite_difference(x, dt: float):
    """Time derivative of ``x (T, ...)``: central differences inside, one-sided at the ends."""
    xp = array_module(x)
    x = xp.asarray(x)
    if x.shape[0] < 2:
        return xp.zeros_like(x)
    d = xp.concatenate([x[1:2] - x[0:1], 0.5 * (x[2:] - x[:-2]), x[-1:] - x[-2:-1]], axis=0)
    return d / dt


def frame_from_vectors(primary, hint, body_primary, body_hint):
    """Rotation ``R`` with ``R @ body_primary ∝ primary`` and ``R @ body_hint`` as close to ``hint`` as it can.

    Both pairs are orthonormalised by Gram–Schmidt (the primary direction is matched exactly, the hint
    only fixes the twist about it). ``primary``/``hint`` are world vectors ``(..., 3)``;
    ``body_primary``/``body_hint`` are the same two directions in the body frame ``(3,)``.
    """
    xp = array_module(primary, hint, body_primary, body_hint)

    def basis(p, h):
        p, h = xp.broadcast_arrays(xp.asarray(p), xp.asarray(h))
        e1 = normalize(p)
        e2 = normalize(h - xp.sum(h * e1, axis=-1, keepdims=True) * e1)
        return xp.stack([e1, e2, xp.cross(e1, e2)], axis=-1)  # columns

    world = basis(primary, hint)
    body = basis(body_primary, body_hint)
    return world @ xp.swapaxes(body, -1, -2)


def twist_angle(m, axis):
    """Angle of the twist of rotation matrices ``m`` about the unit ``axis`` (swing–twist split).

    Writing ``R = R_swing @ R_twist(axis, θ)`` with ``R_swing`` a rotation about an axis ⟂ ``axis``,
    ``θ = 2 atan2(q_v · axis, q_w)`` for ``q = quat(R)`` (the same for the other order of the split);
    this is the projection of a 3-DoF rotation onto one hinge, exact when ``R`` is a rotation about ``axis``.
    """
    xp = array_module(m, axis)
    q = mat_to_quat(m)
    axis = normalize(xp.asarray(axis))
    t = 2.0 * xp.arctan2(xp.sum(q[..., 1:] * axis, axis=-1), q[..., 0])
    return xp.arctan2(xp.sin(t), xp.cos(t))
