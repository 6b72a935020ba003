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


def batch(N, K, H, E, dtype, *, masked=(), seed=0):
  """N queries' inputs stacked: (N,H,E), (N,K,H), (N,K,E)."""
  rows = [inputs(K, H, E, dtype, masked=masked, seed=seed + n) for n in range(N)]
  return tuple(jnp.stack([r[i] for r in rows]) for i in range(3))


def assert_matches_float64(out, qe, bias, e, scale, *, a_atol, ebar_rtol):
  a, ebar = (np.asarray(jnp.asarray(x, jnp.float32), np.float64) for x in out)
  for n in range(len(qe)):
    a64, ebar64 = numpy_edge_softmax(qe[n], bias[n], e[n], scale)
    np.testing.assert_allclose(a[n], a64, atol=a_atol, err_msg=f"query {n}")
    np.testing.assert_allclose(ebar[n], ebar64, atol=ebar_rtol * np.abs(ebar64).max(), err_msg=f"query {n}")


# 10M's scene and RR blocks; heads and channels that are not powers of two; edges wider than a
# chunk and not a multiple of one; a key set smaller than Triton's smallest dot.
SHAPES = [(50, 4, 256), (25, 4, 256), (50, 12, 768), (7, 3, 40), (33, 6, 300)]


@pytest.mark.parametrize("K,H,E", SHAPES)
@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_edge_softmax_kernel_matches_float64(K, H, E, dtype):
  """Three queries in two programs of two (the last runs one past the end, masked)."""
  qe, bias, e = batch(3, K, H, E, jnp.dtype(dtype), masked=(0, K // 2))
  scale = 1.0 / np.sqrt(E)
  a, ebar = ks.pallas(qe, bias, e, scale, interpret=True, queries=2)
  assert a.dtype == jnp.float32 and ebar.dtype == jnp.dtype(dtype) and ebar.shape == (3, H, E)
  # bf16 rounds the weights once more before the edge mean (as the model's matmuls do), and
  # stores the mean in bf16.
  tol = 1e-5 if dtype == "float32" else 1e-2
  assert_matches_float64((a, ebar), qe, bias, e, scale, a_atol=1e-6 if dtype == "float32" else 1e-5,
                         ebar_rtol=tol)
  assert np.all(np.asarray(a)[:, [0, K // 2]] == 0)  # masked keys get no weight
  np.testing.assert_allclose(np.asarray(a).sum(axis=1), 1.0, atol=1e-5)


@pytest.mark.parametrize("queries", [1, 4, 6, 9])
def test_every_blocking_gives_the_same_result(queries):
  """One query a program, a loop that leaves a remainder (6 = 4 + 2), one program for all, and
  more queries a program than there are."""
  qe, bias, e = batch(6, 25, 4, 64, jnp.float32, masked=(3,), seed=7)
  out = ks.pallas(qe, bias, e, 0.25, interpret=True, queries=queries, stages=2)
  assert_matches_float64(out, qe, bias, e, 0.25, a_atol=1e-6, ebar_rtol=1e-5)


def test_narrow_chunks_give_the_same_result():
  """Four 16-channel chunks (the edges read again in the second pass) in a loop of 4 queries."""
  qe, bias, e = batch(6, 25, 4, 64, jnp.float32, masked=(3,), seed=8)
  out = ks.pallas(qe, bias, e, 0.25, interpret=True, queries=4, stages=2, chunk=16)
  assert_matches_float64(out, qe, bias, e, 0.25, a_atol=1e-6, ebar_rtol=1e-5)
  with pytest.raises(ValueError, match="chunk 48"):
    ks.pallas(qe, bias, e, 0.25, interpret=True, chunk=48)


@pytest.mark.parametrize("dtype,chunk", [("float32", 256), ("bfloat16", 256), ("float32", 16)])
def test_key_segments_are_one_softmax(dtype, chunk):
  """Edges in three segments (7, 13 and 5 keys, masked keys in two of them) give what their
  concatenation gives: one softmax over all 25 keys, one edge mean; over 3 queries in programs of
  2 and, at chunk 16, in three chunks of edge channels."""
  dt = jnp.dtype(dtype)
  qe, bias, e = batch(3, 25, 3, 40, dt, masked=(2, 19), seed=11)
  segs = (e[:, :7], e[:, 7:20], e[:, 20:])
  out = ks.pallas(qe, bias, segs, 0.2, interpret=True, queries=2, chunk=chunk)
  tol = (1e-6, 1e-5) if dtype == "float32" else (1e-5, 1e-2)
  assert_matches_float64(out, qe, bias, e, 0.2, a_atol=tol[0], ebar_rtol=tol[1])
  ref = ks._reference_batch(qe, bias, segs, 0.2)
  np.testing.assert_allclose(np.asarray(ref[0]), np.asarray(out[0]), atol=tol[0])
  with pytest.raises(ValueError, match=r"segments of \[7, 13\] keys for bias's 25"):
    ks.pallas(qe, bias, segs[:2], 0.2, interpret=True)
  with pytest.raises(ValueError, match="of one width"):
    ks.pallas(qe, bias, (e[:, :7], e[:, 7:, :30]), 0.2, interpret=True)


def test_stages_are_cut_to_the_shared_memory_the_h100_had():
  """The shared-memory model against what Triton did on the H100 (2026-12-22, bf16 edges): the
  one size it reported exactly, and the blockings that ran or overflowed, by preset and block."""
  assert ks.shared_bytes(50, 12, 768, 2, stages=2) == 352_256  # 0.2B's scene block, its message
  ran = {(50, 4, 256): 3, (25, 4, 256): 3, (50, 12, 768): 1, (25, 12, 768): 2}  # deepest that ran
  for (K, H, E), deepest in ran.items():
    assert ks.fit_stages(K, H, E, 2, stages=3) == deepest, (K, H, E)
    assert ks.shared_bytes(K, H, E, 2, deepest) <= ks.SHARED_BYTES
    if deepest < 3:  # one deeper overflowed
      assert ks.shared_bytes(K, H, E, 2, deepest + 1) > ks.SHARED_BYTES
  assert ks.fit_stages(1024, 16, 4096, 4, stages=3) == 1  # nothing fits: one stage still runs


@pytest.mark.parametrize("K,H,E", SHAPES[:2])
def test_reference_matches_float64_and_the_kernel(K, H, E):
  qe, bias, e = batch(5, K, H, E, jnp.bfloat16, seed=1)
  ref = jax.vmap(lambda *x: ks.reference(*x, 0.125))(qe, bias, e)
  ker = ks.pallas(qe, bias, e, 0.125, interpret=True)
  assert_matches_float64(ref, qe, bias, e, 0.125, a_atol=1e-5, ebar_rtol=1e-2)
  np.testing.assert_allclose(np.asarray(ker[0]), np.asarray(ref[0]), atol=1e-6)
  np.testing.assert_allclose(np.asarray(ker[1], np.float32), np.asarray(ref[1], np.float32),
                             atol=1e-2 * float(jnp.abs(ref[1].astype(jnp.float32)).max()))


def test_kernel_vmaps_over_grasps():
  """vmap over grasps is how the model calls it: it becomes the grid's outer axis."""
  per_grasp = [batch(3, 9, 2, 48, jnp.float32, seed=10 * b) for b in range(2)]
  qe, bias, e = (jnp.stack([g[i] for g in per_grasp]) for i in range(3))
  a, ebar = jax.vmap(lambda *x: ks.pallas(*x, 0.5, interpret=True))(qe, bias, e)
  for b in range(2):
    assert_matches_float64((a[b], ebar[b]), qe[b], bias[b], e[b], 0.5, a_atol=1e-6, ebar_rtol=1e-5)


def test_kernel_lowers_to_triton():
  """What the GPU gets: the kernel's Triton IR, lowered here for CUDA (no GPU needed), at 10M's
  and 0.2B's shapes (one query a program, a pipelined loop of four, and the scene block's two
  key segments) under the grasps' vmap. Interpret mode never sees Triton's lowering."""
  cases = [((50, 4, 256), 1, None), ((25, 12, 768), 4, None), ((50, 4, 256), 4, 25)]
  for (K, H, E), queries, split in cases:
    qe, bias, e = batch(25, K, H, E, jnp.bfloat16)
    edges = e if split is None else (e[:, :split], e[:, split:])  # the scene block's two segments
    f = jax.jit(jax.vmap(lambda qe, bias, e: ks.pallas(qe, bias, e, 0.125, queries=queries, stages=2)))
    args = jax.tree.map(lambda x: jnp.stack([x, x]), (qe, bias, edges))  # two grasps
    text = f.trace(*args).lower(lowering_platforms=("cuda",)).as_text()
    assert text.count("xla.gpu.triton") == 1 and 'name = "edge_softmax"' in text


def test_edge_softmax_gradient_matches_finite_differences(monkeypatch):
  monkeypatch.setattr(ks, "implementation", lambda: "interpret")
  qe, bias, e = (jnp.asarray(x, jnp.float64) for x in batch(2, 6, 2, 20, jnp.float32, seed=4))
  loss = lambda qe, bias, e: sum(jnp.sum(jnp.sin(y)) for y in ks.edge_softmax(qe, bias, e, 0.3))
  check_grads(loss, (qe, bias, e), order=1, modes=["rev"], atol=1e-4, rtol=1e-4)
  # and through key segments, each getting its own gradient
  check_grads(loss, (qe, bias, (e[:, :2], e[:, 2:])), order=1, modes=["rev"], atol=1e-4, rtol=1e-4)
