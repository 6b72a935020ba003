"""kernels/: each Pallas kernel (emulated with interpret=True) against float64 numpy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from kernels import edge_softmax as ks


def numpy_edge_softmax(qe, bias, e, scale):
  """float64 softmax over keys of bias + scale * qe . e, and the weights' mean edge."""
  qe, bias, e = (np.asarray(jnp.asarray(x, jnp.float32), np.float64) for x in (qe, bias, e))
  logits = bias + scale * e @ qe.T
  p = np.exp(logits - logits.max(axis=0))
  a = p / p.sum(axis=0)
  return a, a.T @ e


def inputs(K, H, E, dtype, *, masked=(), seed=0):
  k1, k2, k3 = jax.random.split(jax.random.key(seed), 3)
  qe = jax.random.normal(k1, (H, E), jnp.float32).astype(dtype)
  bias = jax.random.normal(k2, (K, H), jnp.float32)
  bias = bias.at[jnp.asarray(masked, int)].set(-1e30) if masked else bias
  return qe, bias, jax.random.normal(k3, (K, E), jnp.float32).astype(dtype)


# 10M's scene and RR blocks; heads and channels that are not powers of two; edges wider than a
# chunk and not a multiple of one; a key set smaller than Triton's smallest dot.
SHAPES = [(50, 4, 256), (25, 4, 256), (50, 12, 768), (7, 3, 40), (33, 6, 300)]


@pytest.mark.parametrize("K,H,E", SHAPES)
@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_edge_softmax_kernel_matches_float64(K, H, E, dtype):
  qe, bias, e = inputs(K, H, E, jnp.dtype(dtype), masked=(0, K // 2))
  scale = 1.0 / np.sqrt(E)
  a, ebar = ks.pallas(qe, bias, e, scale, interpret=True)
  a64, ebar64 = numpy_edge_softmax(qe, bias, e, scale)
  # bf16 rounds the weights once more before the edge mean (as the model's matmuls do).
  tol = 1e-5 if dtype == "float32" else 1e-2
  np.testing.assert_allclose(np.asarray(a), a64, atol=1e-6 if dtype == "float32" else 1e-5)
  np.testing.assert_allclose(np.asarray(ebar), ebar64, atol=tol * np.abs(ebar64).max())
  assert np.all(np.asarray(a)[[0, K // 2]] == 0)  # masked keys get no weight
  np.testing.assert_allclose(np.asarray(a).sum(axis=0), 1.0, atol=1e-5)


@pytest.mark.parametrize("K,H,E", SHAPES[:2])
def test_reference_matches_float64_and_the_kernel(K, H, E):
  qe, bias, e = inputs(K, H, E, jnp.bfloat16, seed=1)
  ref, ker = ks.reference(qe, bias, e, 0.125), ks.pallas(qe, bias, e, 0.125, interpret=True)
  a64, ebar64 = numpy_edge_softmax(qe, bias, e, 0.125)
  np.testing.assert_allclose(np.asarray(ref[0]), a64, atol=1e-5)
  np.testing.assert_allclose(np.asarray(ker[0]), np.asarray(ref[0]), atol=1e-6)
  np.testing.assert_allclose(np.asarray(ker[1]), np.asarray(ref[1]), atol=1e-2 * np.abs(ebar64).max())


def test_kernel_vmaps_over_queries_and_grasps():
  """vmap is how the model calls it (links, then grasps): it becomes the kernel's grid."""
  rows = [[inputs(9, 2, 48, jnp.float32, seed=3 * b + l) for l in range(3)] for b in range(2)]
  qe, bias, e = (jnp.stack([jnp.stack([r[i] for r in row]) for row in rows]) for i in range(3))
  a, ebar = jax.vmap(jax.vmap(lambda *x: ks.pallas(*x, 0.5, interpret=True)))(qe, bias, e)
  for b in range(2):
    for l in range(3):
      a64, ebar64 = numpy_edge_softmax(qe[b, l], bias[b, l], e[b, l], 0.5)
      np.testing.assert_allclose(np.asarray(a[b, l]), a64, atol=1e-6)
      np.testing.assert_allclose(np.asarray(ebar[b, l]), ebar64, atol=1e-5)


def test_edge_softmax_gradient_matches_finite_differences(monkeypatch):
  monkeypatch.setattr(ks, "implementation", lambda: "interpret")
  qe, bias, e = (jnp.asarray(x, jnp.float64) for x in inputs(6, 2, 20, jnp.float32, seed=4))
  loss = lambda qe, bias, e: sum(jnp.sum(jnp.sin(y)) for y in ks.edge_softmax(qe, bias, e, 0.3))
  check_grads(loss, (qe, bias, e), order=1, modes=["rev"], atol=1e-4, rtol=1e-4)
