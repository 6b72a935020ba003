"""Link poses <-> the vectors the diffusion model denoises (REFERENCE.md §2; issue 6).

A link pose T_world_link becomes x = ((t - c) / s, r6) in R^9: the translation normalised by the
object's centre c (mean of its points) and scale s (radius of its points about c, so the object
fits the unit sphere), and the rotation as its first two columns (6D, Zhou et al. 2019), the
layout `trojax.se3` fixes for networks.

Why 6D and not the rotation vector T(R,O) used: Euclidean noise needs a representation without
seams. The rotation vector jumps at angle pi (w and -w(pi - |w|)/|w| are the same rotation), so
nearby rotations can be far apart in R^3 and the noised distribution tears there; 6D is
continuous on all of SO(3), and Gram–Schmidt maps every non-degenerate point of R^6 back to a
rotation, so any denoised vector decodes. On rotations Gram–Schmidt of the two stored columns
returns them unchanged, so decode(encode(T)) == T up to rounding.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from trojax import se3

REP_DIM = 9  # translation (3) + 6D rotation (6)
MIN_SCALE = 1e-4  # metres; keeps a degenerate (single-point) object finite


class Frame(NamedTuple):
  """The object-centric normalisation: world = centre + scale * normalised."""

  centre: jnp.ndarray  # (3,)
  scale: jnp.ndarray  # ()


def object_frame(object_points) -> Frame:
  """(N,3) -> Frame: centred on the mean, scaled into the unit sphere (REFERENCE.md §2)."""
  c = jnp.mean(object_points, axis=0)
  r = jnp.max(jnp.linalg.norm(object_points - c[None], axis=-1))
  return Frame(c, jnp.maximum(r, MIN_SCALE))


def encode(T_world_link, frame: Frame):
  """(...,4,4) -> (...,9)."""
  c = frame.centre.reshape((1,) * (T_world_link.ndim - 2) + (3,))
  t = (T_world_link[..., :3, 3] - c) / frame.scale
  return jnp.concatenate([t, se3.matrix_to_6d(T_world_link[..., :3, :3])], axis=-1)


def decode(x, frame: Frame):
  """(...,9) -> (...,4,4); rotations by Gram–Schmidt, so any non-degenerate x gives a rigid pose."""
  c = frame.centre.reshape((1,) * (x.ndim - 1) + (3,)).astype(x.dtype)
  t = x[..., :3] * frame.scale.astype(x.dtype) + c
  R = se3.matrix_from_6d(x[..., 3:])
  top = jnp.concatenate([R, t[..., :, None]], axis=-1)
  bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], x.dtype), x.shape[:-1] + (1, 4))
  return jnp.concatenate([top, bottom], axis=-2)


def decode_normalised(x):
  """(...,9) -> translation (...,3) and rotation (...,3,3) in the normalised frame (for edges)."""
  return x[..., :3], se3.matrix_from_6d(x[..., 3:])
