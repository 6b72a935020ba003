"""Point-cloud patches for the scene nodes (REFERENCE.md §2, supplementary C).

Both clouds are first expressed in the object frame (centred on the object's mean, scaled into the
unit sphere: `representation.object_frame`). P = 25 centres are farthest-point sampled from the
object cloud and E = 25 from the environment cloud; each centre groups its k nearest points. A
patch is its centre (3), its scale (the radius of its group about the centre, 1) and its points
centred on the centre and divided by that scale (k,3, inside the unit ball), which the VQ-VAE
encodes into a token. Patch geometry is thereby scale-free; the node carries the scale.

Farthest-point sampling starts from the point farthest from the cloud's mean, not from index 0,
so the selected set does not depend on the order of the input points (barring exact ties).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

MIN_PATCH_SCALE = 1e-4  # in object-normalised units; a patch of coincident points stays finite


@dataclasses.dataclass(frozen=True)
class PatchConfig:
  num_object: int = 25  # P, object patches
  num_env: int = 25  # E, environment patches
  object_k: int = 32  # points per object patch (512 points / 25 patches, about 1.6x overlap)
  env_k: int = 64  # points per environment patch (2048 points / 25, sparser cover by design)


class Patches(NamedTuple):
  centre: jnp.ndarray  # (P,3) object-normalised
  scale: jnp.ndarray  # (P,)
  local: jnp.ndarray  # (P,k,3) in the unit ball about the centre


def farthest_point_sample(points_Nx3, num: int):
  """(N,3) -> (num,) int32 indices, greedy farthest-point order."""
  N = points_Nx3.shape[0]
  d0 = jnp.sum(jnp.square(points_Nx3 - jnp.mean(points_Nx3, axis=0)[None]), axis=-1)
  idx = jnp.zeros((num,), jnp.int32).at[0].set(jnp.argmax(d0).astype(jnp.int32))
  dist = jnp.full((N,), jnp.inf, points_Nx3.dtype)

  def body(i, state):
    idx, dist = state
    last = points_Nx3[idx[i - 1]]
    dist = jnp.minimum(dist, jnp.sum(jnp.square(points_Nx3 - last[None]), axis=-1))
    return idx.at[i].set(jnp.argmax(dist).astype(jnp.int32)), dist

  idx, _ = jax.lax.fori_loop(1, num, body, (idx, dist))
  return idx


def group(points_Nx3, centres_Px3, k: int) -> Patches:
  """k nearest points of every centre, normalised into the unit ball."""
  d_PxN = jnp.sum(jnp.square(centres_Px3[:, None, :] - points_Nx3[None, :, :]), axis=-1)
  _, nn_Pxk = jax.lax.top_k(-d_PxN, k)
  rel_Pxkx3 = points_Nx3[nn_Pxk] - centres_Px3[:, None, :]
  scale_P = jnp.maximum(jnp.max(jnp.linalg.norm(rel_Pxkx3, axis=-1), axis=-1), MIN_PATCH_SCALE)
  return Patches(centres_Px3, scale_P, rel_Pxkx3 / scale_P[:, None, None])


def patches(points_Nx3, num: int, k: int) -> Patches:
  """(N,3) object-normalised points -> `num` patches of `k` points."""
  centres = points_Nx3[farthest_point_sample(points_Nx3, num)]
  return group(points_Nx3, centres, k)
