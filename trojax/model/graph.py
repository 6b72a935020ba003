"""T(R,O) Graph++ inputs: scene nodes, link nodes, and RR / OR / ER edges (REFERENCE.md §2).

Nodes. Object and environment nodes: patch centre (3), patch scale (1), VQ-VAE token (64), all in
the object frame. Link nodes: the current noisy pose x (9, `representation`), a geometry vector
[BPS (124), centroid / s (3), radius / s (1)] (link geometry in object-normalised units, so the
network sees the hand's size relative to the object), and the footprint F_pos (7), F_kin (8)
(`trojax.hand.features`), with a mask for the padding to 25 links.

Edges are recomputed from the current noisy poses at every denoising step. With link l at
(t_l, R_l) (R_l by Gram–Schmidt from x's 6D part) and patch centre c_p, each edge is
  RR(i, j) = [R_i^T (t_j - t_i), 6D(R_i^T R_j), |t_j - t_i|]       i.e. vec(T_i^-1 T_j)
  OR(l, p) = [R_l^T (c_p - t_l), 6D(R_l^T),     |c_p - t_l|]       i.e. vec(T_l^-1 [I | c_p])
and ER(l, e) likewise with environment centres: 10 numbers, the 6D rotation instead of the
rotation vector for the reason given in `representation` (smooth), plus the distance, which
attention over contacts needs and a linear layer cannot form.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from trojax import se3
from trojax.model import patches as patches_lib
from trojax.model import representation, vqvae

EDGE_DIM = 10
LINK_GEOMETRY_DIM = 128  # BPS 124 + centroid 3 + radius 1


class LinkInputs(NamedTuple):
  """The hand's graph links as arrays (G = 25 padded links)."""

  bps: jnp.ndarray  # (G,124)
  centroid: jnp.ndarray  # (G,3) metres, link frame
  radius: jnp.ndarray  # (G,) metres
  pos: jnp.ndarray  # (G,7) F_pos
  kin: jnp.ndarray  # (G,8) F_kin
  mask: jnp.ndarray  # (G,) bool, True for real links


class SceneNodes(NamedTuple):
  """P object and E environment nodes, object-normalised."""

  obj_centre: jnp.ndarray  # (P,3)
  obj_scale: jnp.ndarray  # (P,)
  obj_token: jnp.ndarray  # (P,T)
  env_centre: jnp.ndarray  # (E,3)
  env_scale: jnp.ndarray  # (E,)
  env_token: jnp.ndarray  # (E,T)


def link_inputs(features) -> LinkInputs:
  """`HandModel.features` (numpy, host) -> float32 device arrays, whatever x64 says."""
  f32 = lambda a: jnp.asarray(a, jnp.float32)
  return LinkInputs(f32(features.bps), f32(features.centroid), f32(features.radius),
                    f32(features.pos), f32(features.kin), jnp.asarray(features.mask, bool))


def link_geometry(links: LinkInputs, scale):
  """(G,128) [BPS, centroid / s, radius / s] with s the object's scale (metres)."""
  return jnp.concatenate([links.bps, links.centroid / scale, links.radius[:, None] / scale], axis=-1)


def encode_scene(vq_params: dict, patch_cfg, object_points, env_points):
  """(N_o,3), (N_e,3) world points -> (SceneNodes, Frame). Single scene."""
  object_points = jnp.asarray(object_points, jnp.float32)
  env_points = jnp.asarray(env_points, jnp.float32)
  frame = representation.object_frame(object_points)
  norm = lambda p: (p - frame.centre[None]) / frame.scale
  obj = patches_lib.patches(norm(object_points), patch_cfg.num_object, patch_cfg.object_k)
  env = patches_lib.patches(norm(env_points), patch_cfg.num_env, patch_cfg.env_k)
  nodes = SceneNodes(obj.centre, obj.scale, vqvae.tokens(vq_params["object"], obj.local),
                     env.centre, env.scale, vqvae.tokens(vq_params["env"], env.local))
  return nodes, frame


def _norm(v):
  # +1e-12 inside the root keeps the self edge's (zero) distance differentiable.
  return jnp.sqrt(jnp.sum(jnp.square(v), axis=-1, keepdims=True) + 1e-12)


def _to_point_edges(t_Gx3, R_Gx3x3, c_Kx3):
  rel_GxKx3 = jnp.einsum("lji,lkj->lki", R_Gx3x3, c_Kx3[None, :, :] - t_Gx3[:, None, :])
  rot_Gx6 = se3.matrix_to_6d(jnp.swapaxes(R_Gx3x3, -1, -2))
  K = c_Kx3.shape[0]
  return jnp.concatenate([rel_GxKx3, jnp.broadcast_to(rot_Gx6[:, None, :], (t_Gx3.shape[0], K, 6)),
                          _norm(rel_GxKx3)], axis=-1)


def edges(x_Gx9, scene: SceneNodes):
  """Current link vectors -> RR (G,G,10), OR (G,P,10), ER (G,E,10) edge vectors."""
  x_Gx9 = x_Gx9.astype(jnp.float32)
  t_Gx3, R_Gx3x3 = representation.decode_normalised(x_Gx9)
  rel_GxGx3 = jnp.einsum("iba,ijb->ija", R_Gx3x3, t_Gx3[None, :, :] - t_Gx3[:, None, :])
  R_rel_GxGx3x3 = jnp.einsum("iba,jbc->ijac", R_Gx3x3, R_Gx3x3)
  rr = jnp.concatenate([rel_GxGx3, se3.matrix_to_6d(R_rel_GxGx3x3),
                        _norm(rel_GxGx3)], axis=-1)
  return (rr, _to_point_edges(t_Gx3, R_Gx3x3, scene.obj_centre),
          _to_point_edges(t_Gx3, R_Gx3x3, scene.env_centre))
