"""kernels/edge_mlp_softmax.py (emulated with interpret=True) against float64 numpy."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from kernels import edge_mlp_softmax as km

R = 10  # trojax.model.graph.EDGE_DIM


def numpy_edge_mlp_softmax(qe, bias, r, w, b, scale):
  """One query in float64: each segment's hidden edges silu(r w + b), the softmax over all keys
  of bias + scale sum_s qe_s . h_s, and each segment's weighted mean hidden edge."""
  f64 = lambda x: np.asarray(jnp.asarray(x, jnp.float32), np.float64)
  h = [z / (1 + np.exp(-z)) for z in (f64(x) @ f64(wi) + f64(bi) for x, wi, bi in zip(r, w, b))]
  logits = f64(bias) + scale * np.concatenate([x @ f64(q).T for q, x in zip(qe, h)])
  p = np.exp(logits - logits.max(axis=0))
  a = p / p.sum(axis=0)
  ends = np.cumsum([len(x) for x in h])
  return a, [a[e - len(x):e].T @ x for e, x in zip(ends, h)]


def inputs(N, Ks, H, E, dtype, *, masked=(), seed=0):
  """N queries over segments of Ks keys: qe (tuple of (N,H,E)), bias (N,K,H) with `masked` keys
  at -1e30, r (tuple of (N,K_s,R)), w (tuple of (R,E)), b (tuple of (E,))."""
  ks = iter(jax.random.split(jax.random.key(seed), 4 * len(Ks) + 1))
  qe = tuple(jax.random.normal(next(ks), (N, H, E)).astype(dtype) for _ in Ks)
  bias = jax.random.normal(next(ks), (N, sum(Ks), H))
  bias = bias.at[:, jnp.asarray(masked, int)].set(-1e30) if masked else bias
  r = tuple(jax.random.normal(next(ks), (N, k, R)) for k in Ks)
  w = tuple(jax.random.normal(next(ks), (R, E)) / np.sqrt(R) for _ in Ks)
  b = tuple(0.5 * jax.random.normal(next(ks), (E,)) for _ in Ks)
  return qe, bias, r, w, b


def assert_matches_float64(out, args, scale, *, a_atol, h_rtol):
  qe, bias, r, w, b = args
  a, hbar = out
  for n in range(bias.shape[0]):
    a64, h64 = numpy_edge_mlp_softmax([q[n] for q in qe], bias[n], [x[n] for x in r], w, b, scale)
    np.testing.assert_allclose(np.asarray(a[n], np.float64), a64, atol=a_atol, err_msg=f"query {n}")
    for s, (x, y) in enumerate(zip(hbar, h64)):
      np.testing.assert_allclose(np.asarray(jnp.asarray(x[n], jnp.float32), np.float64), y,
                                 atol=h_rtol * np.abs(y).max(), err_msg=f"query {n} segment {s}")


# 10M's scene block (object and environment kinds) and robot block; 0.2B's scene block; heads,
# channels and keys that are not powers of two, and wider than one chunk.
CASES = [((25, 25), 4, 256), ((25,), 4, 256), ((25, 25), 12, 768), ((7, 13), 3, 40), ((33,), 6, 300)]


@pytest.mark.parametrize("Ks,H,E", CASES)
@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_kernel_matches_float64(Ks, H, E, dtype):
  """Three queries in programs of two (the last runs one past the end, masked), masked keys."""
  args = inputs(3, Ks, H, E, jnp.dtype(dtype), masked=(0, sum(Ks) - 2))
  a, hbar = km.pallas(*args, 0.125, interpret=True, queries=2)
  assert a.dtype == jnp.float32 and all(x.dtype == jnp.dtype(dtype) and x.shape == (3, H, E) for x in hbar)
  tol = (1e-5, 1e-5) if dtype == "float32" else (2e-2, 2e-2)  # bf16 rounds h and the queries
  assert_matches_float64((a, hbar), args, 0.125, a_atol=tol[0], h_rtol=tol[1])
  assert np.all(np.asarray(a)[:, [0, sum(Ks) - 2]] == 0)  # masked keys get no weight
  np.testing.assert_allclose(np.asarray(a).sum(axis=1), 1.0, atol=1e-5)


@pytest.mark.parametrize("queries,chunk", [(1, 256), (4, 256), (4, 16), (9, 32)])
def test_every_blocking_gives_the_same_result(queries, chunk):
  """One query a program, a loop with a remainder (6 = 4 + 2), more queries a program than there
  are; h one chunk (kept) or several (made again for the second pass)."""
  args = inputs(6, (9, 16), 4, 64, jnp.float32, masked=(3,), seed=7)
  out = km.pallas(*args, 0.25, interpret=True, queries=queries, stages=2, chunk=chunk)
  assert_matches_float64(out, args, 0.25, a_atol=1e-6, h_rtol=1e-5)


def test_reference_is_the_kernel_and_vmaps_over_grasps():
  """`edge_mlp_softmax` off the GPU is the reference; under vmap over grasps (the weights shared,
  not batched: as the model calls it) the emulated kernel gives the same."""
  per = [inputs(3, (5, 8), 2, 48, jnp.float32, seed=10 * g) for g in range(2)]
  qe, bias, r = (jax.tree.map(lambda *x: jnp.stack(x), *[p[i] for p in per]) for i in range(3))
  w, b = per[0][3], per[0][4]
  ref = jax.vmap(lambda q, bi, x: km.edge_mlp_softmax(q, bi, x, w, b, 0.5))(qe, bias, r)
  ker = jax.vmap(lambda q, bi, x: km.pallas(q, bi, x, w, b, 0.5, interpret=True))(qe, bias, r)
  for g in range(2):
    assert_matches_float64(jax.tree.map(lambda x: x[g], ker), (jax.tree.map(lambda x: x[g], qe), bias[g],
                           jax.tree.map(lambda x: x[g], r), w, b), 0.5, a_atol=1e-6, h_rtol=1e-5)
  for x, y in zip(jax.tree.leaves(ref), jax.tree.leaves(ker)):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-6)


def test_bad_inputs_are_named():
  qe, bias, r, w, b = inputs(2, (4, 5), 2, 32, jnp.float32)
  with pytest.raises(ValueError, match=r"segments of \[4, 4\] keys for bias's 9"):
    km.pallas(qe, bias, (r[0], r[0]), w, b, interpret=True)
  with pytest.raises(ValueError, match="segment 1"):
    km.pallas(qe, bias, r, (w[0], w[1][:, :16]), b, interpret=True)
  with pytest.raises(ValueError, match="one of each per key segment"):
    km.pallas(qe[:1], bias, r, w, b, interpret=True)
  with pytest.raises(ValueError, match="chunk 48"):
    km.pallas(qe, bias, r, w, b, interpret=True, chunk=48)


def test_gradient_matches_finite_differences(monkeypatch):
  """The custom VJP (the reference's) through every input, the weights included."""
  monkeypatch.setattr(km, "implementation", lambda: "interpret")
  args = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), inputs(2, (3, 4), 2, 20, jnp.float32, seed=4))
  loss = lambda *x: sum(jnp.sum(jnp.sin(y)) for y in jax.tree.leaves(km.edge_mlp_softmax(*x, 0.3)))
  check_grads(loss, args, order=1, modes=["rev"], atol=1e-4, rtol=1e-4)


def test_shared_memory_bound_cuts_stages():
  """The bound grows with the stages and is cut to what an H100 SM offers; one stage always runs."""
  small = km.shared_bytes((25, 25), 4, 256, R, 2, stages=2)
  assert small < km.shared_bytes((25, 25), 4, 256, R, 2, stages=3) and small <= km.SHARED_BYTES
  assert km.fit_stages((25, 25), 4, 256, R, 2, stages=2) == 2
  assert km.fit_stages((1024,), 16, 4096, R, 4, stages=4) == 1


def test_kernel_lowers_to_triton():
  """What the GPU gets, lowered here for CUDA (no GPU needed): 10M's and 0.2B's scene blocks
  (two kinds) and 10M's robot block under the grasps' vmap, the weights unbatched. Interpret
  mode never sees Triton's lowering."""
  for Ks, H, E, queries in [((25, 25), 4, 256, 4), ((25, 25), 12, 768, 4), ((25,), 4, 256, 1)]:
    qe, bias, r, w, b = inputs(25, Ks, H, E, jnp.bfloat16)
    f = jax.jit(jax.vmap(lambda q, bi, x: km.pallas(q, bi, x, w, b, 0.125, queries=queries)))
    two = jax.tree.map(lambda x: jnp.stack([x, x]), (qe, bias, r))  # two grasps
    text = f.trace(*two).lower(lowering_platforms=("cuda",)).as_text()
    assert text.count("xla.gpu.triton") == 1 and 'name = "edge_mlp_softmax"' in text


def test_the_model_lowers_to_triton_in_fused_mlp_order(monkeypatch):
  """10M's forward in the "fused_mlp" order, vmapped over grasps with the layer loop unrolled (as
  trojax.sample runs it on a GPU), lowered for CUDA with the kernel as a GPU picks it: the kernel
  in both block kinds (the scene's two edge kinds, the robot's one), nothing else of the model in
  the way of the GPU's lowering (no GPU needed)."""
  from trojax import model
  from trojax.model import denoiser, graph

  monkeypatch.setattr(km, "implementation", lambda: "pallas")
  cfg = dataclasses.replace(model.preset("10M").denoiser, edge_attention="fused_mlp", scan_layers=False)
  p = jax.eval_shape(lambda: denoiser.init(jax.random.key(0), cfg))
  f32 = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32)
  G, P, T = 25, 25, cfg.token_dim  # links; object and environment nodes each
  links = graph.LinkInputs(f32(G, 124), f32(G, 3), f32(G), f32(G, 7), f32(G, 8), jax.ShapeDtypeStruct((G,), bool))
  scene = graph.SceneNodes(f32(P, 3), f32(P), f32(P, T), f32(P, 3), f32(P), f32(P, T))
  x = f32(2, G, 9)
  f = jax.jit(lambda p, x, lk, sc: jax.vmap(lambda xi: denoiser.apply(p, cfg, xi, 500, lk, sc, 0.05))(x))
  text = f.trace(p, x, links, scene).lower(lowering_platforms=("cuda",)).as_text()
  assert text.count("xla.gpu.triton") == 2 and text.count('name = "edge_mlp_softmax"') == 2
