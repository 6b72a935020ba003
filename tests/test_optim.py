"""AdamW against a float64 numpy transcription of its documented rule; clipping and the schedule."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from trojax import optim


def reference_lr(cfg, k):
  if k + 1 <= cfg.warmup_steps or cfg.decay_steps is None:
    return cfg.lr * min(1.0, (k + 1) / cfg.warmup_steps)
  progress = min(max((k + 1 - cfg.warmup_steps) / (cfg.decay_steps - cfg.warmup_steps), 0.0), 1.0)
  return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress)))


def reference_adamw(cfg, params, grads_seq):
  p = {k: v.astype(np.float64) for k, v in params.items()}
  m = {k: np.zeros_like(v) for k, v in p.items()}
  v = {k: np.zeros_like(x) for k, x in p.items()}
  for k, grads in enumerate(grads_seq):
    g = {n: x.astype(np.float64) for n, x in grads.items()}
    norm = math.sqrt(sum(float(np.sum(x * x)) for x in g.values()))
    if cfg.clip_norm is not None and norm > cfg.clip_norm:
      g = {n: x * cfg.clip_norm / norm for n, x in g.items()}
    lr = reference_lr(cfg, k)
    for n in p:
      m[n] = cfg.b1 * m[n] + (1 - cfg.b1) * g[n]
      v[n] = cfg.b2 * v[n] + (1 - cfg.b2) * g[n] ** 2
      mh, vh = m[n] / (1 - cfg.b1 ** (k + 1)), v[n] / (1 - cfg.b2 ** (k + 1))
      wd = cfg.weight_decay if p[n].ndim >= 2 else 0.0
      p[n] = p[n] - lr * (mh / (np.sqrt(vh) + cfg.eps) + wd * p[n])
  return p


@pytest.mark.parametrize("decay_steps", [None, 20])
def test_adamw_matches_float64_reference(decay_steps):
  rng = np.random.default_rng(0)
  params = {"w": rng.normal(size=(4, 3)).astype(np.float32), "b": rng.normal(size=(3,)).astype(np.float32)}
  grads_seq = [{n: (rng.normal(size=x.shape) * (3.0 if k % 3 == 0 else 0.1)).astype(np.float32)
                for n, x in params.items()} for k in range(20)]
  cfg = optim.AdamWConfig(lr=1e-2, warmup_steps=5, decay_steps=decay_steps, weight_decay=0.1, clip_norm=1.0)
  update = jax.jit(lambda g, s, p: optim.update(cfg, g, s, p))
  p = {n: jnp.asarray(x) for n, x in params.items()}
  state = optim.init(p)
  for g in grads_seq:
    p, state, _ = update({n: jnp.asarray(x) for n, x in g.items()}, state, p)
  ref = reference_adamw(cfg, params, grads_seq)
  assert int(state.step) == 20 and p["w"].dtype == jnp.float32 and state.mu["w"].dtype == jnp.float32
  for n in params:
    np.testing.assert_allclose(np.asarray(p[n]), ref[n], rtol=1e-5, atol=1e-6)


def test_clipping_and_schedule():
  tree = {"a": jnp.asarray([3.0, 4.0], jnp.float32), "b": jnp.asarray([[12.0]], jnp.float32)}
  clipped, norm = optim.clip_by_global_norm(tree, 1.0)
  np.testing.assert_allclose(float(norm), 13.0, rtol=1e-6)
  np.testing.assert_allclose(float(optim.global_norm(clipped)), 1.0, rtol=1e-6)
  same, _ = optim.clip_by_global_norm(tree, 100.0)
  np.testing.assert_array_equal(same["a"], tree["a"])
  cfg = optim.AdamWConfig(lr=1.0, warmup_steps=10, decay_steps=30, min_lr_ratio=0.1)
  lrs = np.asarray([float(optim.learning_rate(cfg, k)) for k in range(40)])
  np.testing.assert_allclose(lrs[:10], np.arange(1, 11) / 10, rtol=1e-6)
  assert np.all(np.diff(lrs[9:30]) < 0) and abs(lrs[29] - 0.1) < 1e-6 and np.all(lrs[30:] == lrs[29])
  flat = optim.AdamWConfig(lr=2.0, warmup_steps=4)
  assert float(optim.learning_rate(flat, 100)) == 2.0
