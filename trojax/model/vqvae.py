"""VQ-VAE patch encoder for object and environment patches (van den Oord et al. 2017; REFERENCE §2).

encoder: a small PointNet over the patch's k normalised points (shared per-point MLP, max-pool,
MLP) -> z_e (64). codebook: K vectors; z_q is the nearest one, passed to the decoder with the
straight-through estimator z_e + sg(z_q - z_e). decoder: MLP z -> (k,3) points.
loss = chamfer(decoded, patch) + |sg(z_e) - z_q|^2 + beta |z_e - sg(z_q)|^2  (codebook and
commitment terms, beta = 0.25 as in the paper). The denoiser's node token is z_q: the VQ-VAE is
trained first and frozen during diffusion training (the training issue).
Single patch functions; `tokens` vmaps over a cloud's patches.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from trojax.model import nn


@dataclasses.dataclass(frozen=True)
class VQConfig:
  points: int = 32  # k, points per patch (must match PatchConfig)
  token_dim: int = 64  # node token width (REFERENCE §2)
  codebook_size: int = 512  # K
  point_mlp: tuple[int, ...] = (64, 128, 256)  # shared per-point layers
  encoder_head: tuple[int, ...] = (256,)  # after max-pool, before the token
  decoder: tuple[int, ...] = (256, 256)  # hidden widths
  beta: float = 0.25  # commitment weight


def init(key, cfg: VQConfig) -> dict:
  k1, k2, k3, k4 = jax.random.split(key, 4)
  return {
      "point": nn.mlp_init(k1, (3,) + cfg.point_mlp),
      "head": nn.mlp_init(k2, (cfg.point_mlp[-1],) + cfg.encoder_head + (cfg.token_dim,)),
      "codebook": jax.random.normal(k3, (cfg.codebook_size, cfg.token_dim), nn.PARAM_DTYPE),
      "decoder": nn.mlp_init(k4, (cfg.token_dim,) + cfg.decoder + (3 * cfg.points,)),
  }


def encode(p: dict, local_kx3):
  """(k,3) normalised patch -> z_e (T,), float32."""
  f_kxD = nn.mlp(p["point"], local_kx3.astype(jnp.float32), final_activation=True)
  return nn.mlp(p["head"], jnp.max(f_kxD, axis=0))


def quantize(codebook_KxT, z_T):
  """-> (z_q with straight-through gradient, code index, codebook loss, commitment loss)."""
  d_K = jnp.sum(jnp.square(codebook_KxT - z_T[None]), axis=-1)
  i = jnp.argmin(d_K)
  e_T = codebook_KxT[i]
  codebook_loss = jnp.mean(jnp.square(jax.lax.stop_gradient(z_T) - e_T))
  commit_loss = jnp.mean(jnp.square(z_T - jax.lax.stop_gradient(e_T)))
  return z_T + jax.lax.stop_gradient(e_T - z_T), i, codebook_loss, commit_loss


def decode(p: dict, cfg: VQConfig, z_T):
  """(T,) -> (k,3) reconstructed normalised patch."""
  return nn.mlp(p["decoder"], z_T).reshape(cfg.points, 3)


def chamfer(a_Nx3, b_Mx3):
  """Symmetric mean squared nearest-neighbour distance."""
  d_NxM = jnp.sum(jnp.square(a_Nx3[:, None, :] - b_Mx3[None, :, :]), axis=-1)
  return jnp.mean(jnp.min(d_NxM, axis=1)) + jnp.mean(jnp.min(d_NxM, axis=0))


def patch_loss(p: dict, cfg: VQConfig, local_kx3):
  """One patch -> (loss, (chamfer, codebook, commitment, code index))."""
  z_q, i, cb, commit = quantize(p["codebook"], encode(p, local_kx3))
  rec = chamfer(decode(p, cfg, z_q), local_kx3.astype(jnp.float32))
  return rec + cb + cfg.beta * commit, (rec, cb, commit, i)


def loss(p: dict, cfg: VQConfig, local_Bxkx3):
  """Mean over a batch of patches -> (loss, metrics dict)."""
  total, (rec, cb, commit, idx) = jax.vmap(lambda x: patch_loss(p, cfg, x))(local_Bxkx3)
  used = jnp.sum(jnp.zeros((cfg.codebook_size,), jnp.int32).at[idx].set(1))
  return jnp.mean(total), {"chamfer": jnp.mean(rec), "codebook": jnp.mean(cb),
                           "commitment": jnp.mean(commit), "codes_used": used}


def tokens(p: dict, local_Pxkx3):
  """(P,k,3) -> (P,T) quantised tokens, with no gradient into the (frozen) VQ-VAE."""
  p = jax.lax.stop_gradient(p)
  return jax.vmap(lambda x: quantize(p["codebook"], encode(p, x))[0])(local_Pxkx3)
