"""Rotations and rigid transforms in jax.numpy.

Layout: a pose is a (..., 4, 4) homogeneous matrix `T_a_b` (frame b expressed in frame a) inside
all math; the network sees (..., 9) = translation (3) + the first two columns of R (6D, Zhou et
al. 2019). Rotation vectors are (..., 3), axis times angle. Quaternions are (..., 4) wxyz.

Functions are written for one sample and broadcast over leading axes where noted.
"""

from __future__ import annotations

import jax.numpy as jnp

_EPS = 1e-12


def skew(w):
  """(3,) -> (3,3) cross-product matrix."""
  z = jnp.zeros_like(w[0])
  return jnp.array([[z, -w[2], w[1]], [w[2], z, -w[0]], [-w[1], w[0], z]])


def rot_axis_angle(axis, angle):
  """Rotation by `angle` (scalar) about the unit vector `axis` (3,): Rodrigues' formula.

  Written for a unit axis with a separate angle so that it is smooth at angle 0 (no division).
  """
  K = skew(axis)
  return jnp.eye(3, dtype=K.dtype) + jnp.sin(angle) * K + (1.0 - jnp.cos(angle)) * (K @ K)


def exp_so3(w):
  """(3,) rotation vector -> (3,3). NaN-safe at zero (and its gradient too)."""
  theta2 = jnp.sum(w * w)
  small = theta2 < 1e-12
  # The double-where keeps sqrt's gradient finite at 0: the unused branch sees a safe value.
  theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
  a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
  b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / jnp.where(small, 1.0, theta2))
  K = skew(w)
  return jnp.eye(3, dtype=w.dtype) + a * K + b * (K @ K)


def log_so3(R):
  """(3,3) -> (3,) rotation vector with angle in [0, pi]. NaN-safe near 0 and pi."""
  cos = jnp.clip((jnp.trace(R) - 1.0) / 2.0, -1.0, 1.0)
  theta = jnp.arccos(cos)
  v = jnp.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
  sin = jnp.sin(theta)
  near_zero = theta < 1e-6
  near_pi = theta > jnp.pi - 1e-4
  scale = jnp.where(near_zero, 0.5 + theta ** 2 / 12.0, theta / (2.0 * jnp.where(near_zero, 1.0, sin)))
  w_regular = scale * v
  # Near pi the antisymmetric part vanishes; the axis comes from the diagonal of (R + I) / 2.
  B = (R + jnp.eye(3, dtype=R.dtype)) / 2.0
  diag = jnp.sqrt(jnp.clip(jnp.diag(B), 0.0, None))
  k = jnp.argmax(diag)
  axis = B[k] / jnp.maximum(diag[k], _EPS)
  axis = axis * jnp.where(jnp.dot(axis, v) < 0, -1.0, 1.0)
  axis = axis / jnp.maximum(jnp.linalg.norm(axis), _EPS)
  return jnp.where(near_pi, theta * axis, w_regular)


def make(R, t):
  """(3,3), (3,) -> (4,4)."""
  top = jnp.concatenate([R, t[:, None]], axis=1)
  bottom = jnp.array([[0.0, 0.0, 0.0, 1.0]], dtype=top.dtype)
  return jnp.concatenate([top, bottom], axis=0)


def translation(t):
  """(3,) -> (4,4) pure translation."""
  return make(jnp.eye(3, dtype=t.dtype), t)


def inverse(T):
  """(...,4,4) rigid inverse, without a general matrix inverse."""
  R, t = T[..., :3, :3], T[..., :3, 3]
  Rt = jnp.swapaxes(R, -1, -2)
  ti = -jnp.einsum("...ij,...j->...i", Rt, t)
  out = jnp.zeros_like(T)
  out = out.at[..., :3, :3].set(Rt).at[..., :3, 3].set(ti).at[..., 3, 3].set(1.0)
  return out


def quat_to_matrix(q):
  """(4,) wxyz -> (3,3); q need not be normalised."""
  q = q / jnp.linalg.norm(q)
  w, x, y, z = q
  return jnp.array([
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ])


def matrix_to_quat(R):
  """(3,3) -> (4,) wxyz with w >= 0 (MuJoCo's order); Shepperd's method, the four cases
  computed and the best-conditioned one picked, so it is jit- and vmap-friendly."""
  tr = R[0, 0] + R[1, 1] + R[2, 2]
  cands = jnp.stack([
      jnp.stack([1.0 + tr, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]),
      jnp.stack([R[2, 1] - R[1, 2], 1.0 + R[0, 0] - R[1, 1] - R[2, 2], R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]]),
      jnp.stack([R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1.0 - R[0, 0] + R[1, 1] - R[2, 2], R[1, 2] + R[2, 1]]),
      jnp.stack([R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1.0 - R[0, 0] - R[1, 1] + R[2, 2]])])
  k = jnp.argmax(jnp.stack([tr, R[0, 0], R[1, 1], R[2, 2]]))
  q = cands[k]
  q = q / jnp.linalg.norm(q)
  return q * jnp.where(q[0] < 0, -1.0, 1.0)


def matrix_to_6d(R):
  """(...,3,3) -> (...,6): the first two columns, stacked column by column."""
  return jnp.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def matrix_from_6d(d6):
  """(...,6) -> (...,3,3) by Gram–Schmidt; exact inverse of matrix_to_6d on rotations."""
  a, b = d6[..., :3], d6[..., 3:]
  x = a / jnp.maximum(jnp.linalg.norm(a, axis=-1, keepdims=True), _EPS)
  b = b - jnp.sum(x * b, axis=-1, keepdims=True) * x
  y = b / jnp.maximum(jnp.linalg.norm(b, axis=-1, keepdims=True), _EPS)
  z = jnp.cross(x, y)
  return jnp.stack([x, y, z], axis=-1)
