"""AdamW in plain JAX (Loshchilov & Hutter 2019), with the training recipe of supplementary C.

Per step k (0-based), with gradients g clipped to global norm `clip_norm` first:
  m = b1 m + (1 - b1) g,  v = b2 v + (1 - b2) g^2,  m^ = m / (1 - b1^(k+1)),  v^ = v / (1 - b2^(k+1))
  p = p - lr(k) (m^ / (sqrt(v^) + eps) + wd p)      (decoupled decay, on arrays with ndim >= 2 only:
                                                       matrices and tables, not biases or gains)
lr(k): linear warm-up lr (k+1) / warmup_steps for k < warmup_steps, then constant, or with
`decay_steps` set a cosine from lr at the end of warm-up to min_lr_ratio * lr at step decay_steps.
The state is a plain pytree (a NamedTuple of step, m, v), float32 like the master parameters.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class AdamWConfig:
  lr: float = 1e-4  # peak learning rate (supplementary C)
  b1: float = 0.9
  b2: float = 0.999
  eps: float = 1e-8
  weight_decay: float = 0.01
  warmup_steps: int = 1000  # supplementary C
  decay_steps: int | None = None  # total steps of the cosine decay; None keeps lr after warm-up
  min_lr_ratio: float = 0.1  # floor of the cosine, as a fraction of lr
  clip_norm: float | None = 1.0  # global gradient norm (supplementary C); None disables


class AdamWState(NamedTuple):
  step: jax.Array  # () int32, updates applied so far
  mu: object  # first moments, like params
  nu: object  # second moments, like params


def init(params) -> AdamWState:
  zeros = lambda p: jnp.zeros(jnp.shape(p), jnp.float32)
  return AdamWState(jnp.zeros((), jnp.int32), jax.tree.map(zeros, params), jax.tree.map(zeros, params))


def learning_rate(cfg: AdamWConfig, step):
  """lr at 0-based step `step` (warm-up, then constant or cosine)."""
  k = jnp.asarray(step, jnp.float32)
  warm = cfg.lr * jnp.minimum(1.0, (k + 1.0) / max(cfg.warmup_steps, 1))
  if cfg.decay_steps is None:
    return warm
  span = max(cfg.decay_steps - cfg.warmup_steps, 1)
  progress = jnp.clip((k + 1.0 - cfg.warmup_steps) / span, 0.0, 1.0)
  cosine = cfg.min_lr_ratio + (1.0 - cfg.min_lr_ratio) * 0.5 * (1.0 + jnp.cos(math.pi * progress))
  return jnp.where(k + 1.0 <= cfg.warmup_steps, warm, cfg.lr * cosine)


def global_norm(tree):
  return jnp.sqrt(sum(jnp.sum(jnp.square(x.astype(jnp.float32))) for x in jax.tree.leaves(tree)))


def clip_by_global_norm(tree, max_norm: float):
  """-> (tree scaled so its global norm is at most max_norm, the norm before clipping)."""
  norm = global_norm(tree)
  factor = jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-12))
  return jax.tree.map(lambda x: x * factor.astype(x.dtype), tree), norm


def update(cfg: AdamWConfig, grads, state: AdamWState, params):
  """One step -> (new params, new state, {"lr", "grad_norm"})."""
  if cfg.clip_norm is None:
    norm = global_norm(grads)
  else:
    grads, norm = clip_by_global_norm(grads, cfg.clip_norm)
  lr = learning_rate(cfg, state.step)
  k = (state.step + 1).astype(jnp.float32)
  mu = jax.tree.map(lambda m, g: cfg.b1 * m + (1.0 - cfg.b1) * g.astype(jnp.float32), state.mu, grads)
  nu = jax.tree.map(lambda v, g: cfg.b2 * v + (1.0 - cfg.b2) * jnp.square(g.astype(jnp.float32)),
                    state.nu, grads)
  c1, c2 = 1.0 - cfg.b1 ** k, 1.0 - cfg.b2 ** k

  def step(p, m, v):
    decay = cfg.weight_decay if jnp.ndim(p) >= 2 else 0.0
    delta = (m / c1) / (jnp.sqrt(v / c2) + cfg.eps) + decay * p.astype(jnp.float32)
    return (p.astype(jnp.float32) - lr * delta).astype(p.dtype)

  new = jax.tree.map(step, params, mu, nu)
  return new, AdamWState(state.step + 1, mu, nu), {"lr": lr, "grad_norm": norm}
