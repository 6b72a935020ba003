"""Diffusion over link vectors: cosine schedule, the training loss, DDIM and conditioned sampling.

Supplementary C and REFERENCE.md §3:
- Cosine schedule (Nichol & Dhariwal 2021), T = 1000, s = 0.008: alpha_bar(t) = f(t+1) / f(0),
  f(u) = cos^2((u/T + s) / (1 + s) * pi/2), t = 0..T-1, betas clipped at 0.999.
- Loss: epsilon prediction; N_t = 5 timesteps per graph; gamma_pos MSE(position noise) +
  gamma_rot MSE(rotation noise), averaged over real links only, then over graphs.
- DDIM (Song et al. 2021), 20 steps on the trailing grid 999, 949, ..., 49 -> clean, eta = 1:
    x0 = (x_t - sqrt(1 - a_t) eps) / sqrt(a_t)   (clipped: translations to +-clip_translation in
                                                  object units, 6D entries to [-1, 1])
    sigma = eta sqrt((1 - a_prev) / (1 - a_t)) sqrt(1 - a_t / a_prev)
    x_prev = sqrt(a_prev) x0 + sqrt(1 - a_prev - sigma^2) eps + lambda sigma z,
  with eps recomputed from the clipped (and guided) x0, and lambda = 0.2 as in T(R,O).
- Orientation-conditioned sampling (T(R,O)): start at t* where 1 - alpha_bar ~ (theta/1.596)^2
  (theta = 90 deg) from the rest-pose hand with its palm at the target orientation, on the
  grid's share of steps below t*; at step i of M rotate every link's x0 (about the object
  centre) by exp(s(i) log(R_target R_palm^-1)), s(i) = 0.5 sin(i pi / 2M), where R_palm is the
  palm rotation implied by x0 (a weighted chordal mean over links, see `palm_rotation`).
Single sample throughout; vmap at the edge.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from trojax import se3
from trojax.model import denoiser, graph
from trojax.model.representation import REP_DIM


@dataclasses.dataclass(frozen=True)
class DiffusionConfig:
  timesteps: int = 1000  # T
  s: float = 0.008  # cosine schedule offset
  max_beta: float = 0.999
  num_t: int = 5  # N_t, timesteps per graph in a training batch
  gamma_pos: float = 1.0
  gamma_rot: float = 1.0
  steps: int = 20  # DDIM steps
  eta: float = 1.0
  noise_scale: float = 0.2  # lambda, scale of DDIM's fresh noise (T(R,O))
  clip_translation: float = 10.0  # |x0| bound on normalised translations (object radii)
  condition_angle: float = math.pi / 2  # theta for the conditioned start


def alpha_bar(cfg: DiffusionConfig) -> np.ndarray:
  """(T,) float64 cumulative alpha at t = 0..T-1 (t = 0 is the least noisy)."""
  T = cfg.timesteps
  f = np.cos((np.arange(T + 1) / T + cfg.s) / (1 + cfg.s) * np.pi / 2) ** 2
  ab = f / f[0]
  beta = np.clip(1.0 - ab[1:] / ab[:-1], 0.0, cfg.max_beta)
  return np.cumprod(1.0 - beta)


def q_sample(ab_T, x0, t, eps):
  """Forward process x_t = sqrt(a_t) x0 + sqrt(1 - a_t) eps."""
  a = ab_T[t]
  return jnp.sqrt(a) * x0 + jnp.sqrt(1.0 - a) * eps


class TrainBatch(NamedTuple):
  """B graphs: clean link vectors, the hands' link inputs, the scenes' nodes and scales."""

  x0: jnp.ndarray  # (B,G,9) representation.encode of the graph links' poses
  links: graph.LinkInputs  # each field with a leading B
  scene: graph.SceneNodes  # each field with a leading B
  scale: jnp.ndarray  # (B,) object scale, metres


def graph_loss(p: dict, cfg, x0_Gx9, links: graph.LinkInputs, scene: graph.SceneNodes, scale, *, key):
  """One graph, N_t timesteps -> (loss, (mse_pos, mse_rot)). `cfg` is a ModelConfig."""
  dcfg = cfg.diffusion
  ab_T = jnp.asarray(alpha_bar(dcfg), jnp.float32)
  kt, ke = jax.random.split(key)
  t_N = jax.random.randint(kt, (dcfg.num_t,), 0, dcfg.timesteps)
  eps_NxGx9 = jax.random.normal(ke, (dcfg.num_t,) + x0_Gx9.shape, jnp.float32)
  x0 = x0_Gx9.astype(jnp.float32)
  x_NxGx9 = jax.vmap(lambda t, e: q_sample(ab_T, x0, t, e))(t_N, eps_NxGx9)
  pred = jax.vmap(lambda x, t: denoiser.apply(p, cfg.denoiser, x, t, links, scene, scale))(x_NxGx9, t_N)
  m_G = links.mask.astype(jnp.float32)
  err = jnp.square(pred - eps_NxGx9) * m_G[None, :, None]
  n = jnp.maximum(jnp.sum(m_G), 1.0) * dcfg.num_t
  mse_pos = jnp.sum(err[..., :3]) / (3.0 * n)
  mse_rot = jnp.sum(err[..., 3:]) / (6.0 * n)
  return dcfg.gamma_pos * mse_pos + dcfg.gamma_rot * mse_rot, (mse_pos, mse_rot)


def loss(p: dict, cfg, batch: TrainBatch, *, key):
  """Mean over the batch -> (loss, metrics). Differentiate with respect to `p` (the denoiser)."""
  keys = jax.random.split(key, batch.x0.shape[0])
  total, (pos, rot) = jax.vmap(lambda x, l, s, sc, k: graph_loss(p, cfg, x, l, s, sc, key=k))(
      batch.x0, batch.links, batch.scene, batch.scale, keys)
  return jnp.mean(total), {"mse_pos": jnp.mean(pos), "mse_rot": jnp.mean(rot)}


def ddim_timesteps(cfg: DiffusionConfig, t_start: int | None = None, steps: int | None = None):
  """Trailing DDIM grid from t_start down to clean: (ts, ts_prev) int arrays, -1 meaning clean."""
  t_start = cfg.timesteps - 1 if t_start is None else int(t_start)
  steps = cfg.steps if steps is None else int(steps)
  grid = np.round(np.linspace(t_start, -1, steps + 1)).astype(np.int32)
  return grid[:-1], grid[1:]


def clip_x0(cfg: DiffusionConfig, x0):
  c = cfg.clip_translation
  return jnp.concatenate([jnp.clip(x0[..., :3], -c, c), jnp.clip(x0[..., 3:], -1.0, 1.0)], axis=-1)


def ddim(eps_fn, x_T, cfg: DiffusionConfig, ts, ts_prev, per_step, *, key, guide=None):
  """DDIM from x_T at ts[0] to x_0. eps_fn(x, s) -> eps, with s the step's slice of `per_step` (a
  pytree with a leading axis of len(ts); ts itself for eps_fn(x, t)); guide(x0, i) -> x0
  (i = 1..M)."""
  ab_T = jnp.asarray(alpha_bar(cfg), jnp.float32)
  M = len(ts)

  def step(x, inp):
    i, t, tp, s = inp
    a = ab_T[t]
    ap = jnp.where(tp >= 0, ab_T[jnp.maximum(tp, 0)], 1.0)
    eps = eps_fn(x, s)
    x0 = clip_x0(cfg, (x - jnp.sqrt(1.0 - a) * eps) / jnp.sqrt(a))
    if guide is not None:
      x0 = guide(x0, i + 1)
    eps = (x - jnp.sqrt(a) * x0) / jnp.sqrt(1.0 - a)
    sigma = cfg.eta * jnp.sqrt((1.0 - ap) / (1.0 - a)) * jnp.sqrt(1.0 - a / ap)
    z = jax.random.normal(jax.random.fold_in(key, i), x.shape, jnp.float32)
    direction = jnp.sqrt(jnp.maximum(1.0 - ap - sigma ** 2, 0.0))
    return jnp.sqrt(ap) * x0 + direction * eps + cfg.noise_scale * sigma * z, None

  xs = (jnp.arange(M, dtype=jnp.int32), jnp.asarray(ts, jnp.int32), jnp.asarray(ts_prev, jnp.int32),
        per_step)
  x0, _ = jax.lax.scan(step, x_T.astype(jnp.float32), xs)
  return x0


def sample_links(p: dict, cfg, links: graph.LinkInputs, scene: graph.SceneNodes, scale, *, key):
  """One unconditioned grasp: x_T ~ N(0, I) -> x_0 (G,9). `cfg` is a ModelConfig."""
  k0, k1 = jax.random.split(key)
  x_T = jax.random.normal(k0, (links.mask.shape[0], REP_DIM), jnp.float32)
  ts, ts_prev = ddim_timesteps(cfg.diffusion)
  eps_fn, conds = _denoiser_steps(p, cfg, links, scene, scale, ts)
  return ddim(eps_fn, x_T, cfg.diffusion, ts, ts_prev, conds, key=k1)


def _denoiser_steps(p: dict, cfg, links, scene, scale, ts):
  """eps_fn(x, cond) for `ddim` and the conditioning of every step in `ts`: what depends only on
  the scene, the hand or the timestep is computed here, before the loop, not in each step."""
  sh = denoiser.shared(p, cfg.denoiser, links, scene, scale)
  conds = jax.vmap(lambda t: denoiser.conditioning(p, cfg.denoiser, t))(jnp.asarray(ts, jnp.int32))
  return lambda x, c: denoiser.apply_shared(p, cfg.denoiser, x, c, sh), conds


# Orientation-conditioned sampling -------------------------------------------------------------

def condition_start(cfg: DiffusionConfig) -> tuple[int, int]:
  """(t*, steps): the timestep with 1 - alpha_bar closest to (theta / 1.596)^2, and the share
  of the DDIM steps that lies below it (so conditioned sampling costs proportionally less)."""
  ab = alpha_bar(cfg)
  t_star = int(np.argmin(np.abs((1.0 - ab) - (cfg.condition_angle / 1.596) ** 2)))
  return t_star, max(1, int(round(cfg.steps * (t_star + 1) / cfg.timesteps)))


def guidance_weight(i, M: int):
  """s(i) = 0.5 sin(i pi / 2M), i = 1..M."""
  return 0.5 * jnp.sin(jnp.asarray(i, jnp.float32) * jnp.pi / (2 * M))


def project_so3(M_3x3):
  """Nearest rotation (Frobenius) by SVD, det fixed to +1."""
  U, _, Vt = jnp.linalg.svd(M_3x3)
  d = jnp.sign(jnp.linalg.det(U @ Vt))
  return U @ jnp.diag(jnp.array([1.0, 1.0, 0.0], M_3x3.dtype).at[2].set(d)) @ Vt


def palm_rotation(x_Gx9, R_link_palm_Gx3x3, w_G):
  """Palm rotation implied by the links' rotations: chordal mean of R_l R_link_palm weighted by w
  (high on the palm and finger bases, which barely move with the fingers; 0 on padding)."""
  R_Gx3x3 = se3.matrix_from_6d(x_Gx9[:, 3:])
  return project_so3(jnp.einsum("l,lij,ljk->ik", w_G, R_Gx3x3, R_link_palm_Gx3x3))


def rotate_links(x_Gx9, R_3x3):
  """Rigidly rotates every link about the object centre (the normalised origin)."""
  t = jnp.einsum("ij,lj->li", R_3x3, x_Gx9[:, :3])
  a = jnp.einsum("ij,lj->li", R_3x3, x_Gx9[:, 3:6])
  b = jnp.einsum("ij,lj->li", R_3x3, x_Gx9[:, 6:9])
  return jnp.concatenate([t, a, b], axis=-1)


def palm_guide(R_target_3x3, R_link_palm_Gx3x3, w_G, M: int):
  """guide(x0, i) for `ddim`: pull the implied palm rotation toward the target."""

  def guide(x0, i):
    R_palm = palm_rotation(x0, R_link_palm_Gx3x3, w_G)
    w = guidance_weight(i, M) * se3.log_so3(R_target_3x3 @ R_palm.T)
    return rotate_links(x0, se3.exp_so3(w))

  return guide


def conditioned_links(p: dict, cfg, links: graph.LinkInputs, scene: graph.SceneNodes, scale,
                      x_init_Gx9, R_target_3x3, R_link_palm_Gx3x3, w_G, *, key):
  """One grasp started part-way from x_init (the posed rest hand) and guided toward R_target."""
  t_star, M = condition_start(cfg.diffusion)
  ab = alpha_bar(cfg.diffusion)
  k0, k1 = jax.random.split(key)
  z = jax.random.normal(k0, x_init_Gx9.shape, jnp.float32)
  x_t = math.sqrt(ab[t_star]) * x_init_Gx9.astype(jnp.float32) + math.sqrt(1.0 - ab[t_star]) * z
  ts, ts_prev = ddim_timesteps(cfg.diffusion, t_star, M)
  eps_fn, conds = _denoiser_steps(p, cfg, links, scene, scale, ts)
  guide = palm_guide(R_target_3x3, R_link_palm_Gx3x3, w_G, M)
  return ddim(eps_fn, x_t, cfg.diffusion, ts, ts_prev, conds, key=k1, guide=guide)
