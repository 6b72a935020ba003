"""Fused edge-feature attention weights for one query: a Pallas (Triton) kernel and its reference.

The factored edge attention of trojax.model.denoiser spends the largest share of 10M's time (its
four largest kernels, 28% of the kernel time in the GPU profile of 2026-12-22) in two contractions
over a block's edge features, each a pass over HBM: the logits (q_h . e_k summed over E) and the
attention-weighted edge mean (sum_k a_kh e_k). This kernel does both, and the softmax between
them, in one program per query link, so each edge vector is read from HBM once per block instead
of twice. Both contractions run on tensor cores
(Triton dots) with the heads padded to 16 rows (the smallest a dot takes); the kernel is
memory-bound, so the padding costs no time. Keys, heads and edge channels are padded to powers of
two by masked loads (Triton's tensors must be), so callers pass the model's own shapes.

One query (single sample); vmap over links and grasps at the edge, which becomes the kernel's
grid. `edge_softmax` runs the kernel on a GPU and the reference elsewhere (`implementation`); its
gradient is the reference's (training does not need the kernel). Measured on the H100
(docs/BENCHMARKS.md, 2026-12-22): 1.3x its reference on 10M's scene block, but at 27% of HBM
bandwidth, since one program per query is latency-bound.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

MIN_DOT = 16  # Triton's tl.dot needs every dimension >= 16
CHUNK = 256  # edge channels a program holds at once; wider edges are swept in chunks
NUM_WARPS = 4  # Triton warps per program (one query's K x E edges)


def reference(qe_HxE, bias_KxH, e_KxE, scale: float = 1.0):
  """softmax_k(bias + scale * qe . e) and the weights' mean edge: (a (K,H), ebar (H,E)) float32.

  `qe_HxE` is the query moved onto the edge channels (W_ek^T q, cast to the edges' dtype),
  `bias` the node part of the logits (float32, -1e30 on masked keys); the products accumulate
  in float32.
  """
  f32 = jnp.promote_types(e_KxE.dtype, jnp.float32)  # float64 only in float64 tests
  qe_HxE = qe_HxE.astype(e_KxE.dtype)
  qe_dot_e_KxH = jnp.einsum("he,ke->kh", qe_HxE, e_KxE, preferred_element_type=f32)
  logits_KxH = bias_KxH.astype(f32) + float(scale) * qe_dot_e_KxH
  a_KxH = jax.nn.softmax(logits_KxH, axis=0)
  ebar_HxE = jnp.einsum("kh,ke->he", a_KxH.astype(e_KxE.dtype), e_KxE, preferred_element_type=f32)
  return a_KxH, ebar_HxE


def _pow2(n: int, floor: int = 1) -> int:
  return max(floor, 1 << (n - 1).bit_length())


def _dot(x, y, cx: int, cy: int):
  """x . y contracted over x's axis cx and y's axis cy, accumulated in float32 (pl.dot is gone
  from jax 0.12; dot_general lowers to Triton's dot with the transposes it needs)."""
  acc = jnp.promote_types(x.dtype, jnp.float32)
  return jax.lax.dot_general(x, y, (((cx,), (cy,)), ((), ())), preferred_element_type=acc)


def _kernel(qe_ref, bias_ref, e_ref, a_ref, ebar_ref, *, K: int, H: int, E: int, scale: float):
  from jax.experimental.pallas import triton as plgpu

  Kp, Hp, C = _pow2(K, MIN_DOT), _pow2(H, MIN_DOT), min(CHUNK, _pow2(E, MIN_DOT))
  k_K, h_H = jnp.arange(Kp), jnp.arange(Hp)
  kmask_K, hmask_H = k_K < K, h_H < H
  chunks, cached = range(-(-E // C)), {}

  def edges(c):  # (Kp, C) bf16, zero where padded; kept when the whole row is one chunk
    if c not in cached:
      ch_C = c * C + jnp.arange(C)
      m = kmask_K[:, None] & (ch_C < E)[None, :]
      cached[c] = (ch_C, plgpu.load(e_ref.at[k_K[:, None], ch_C[None, :]], mask=m, other=0.0))
    return cached[c] if len(chunks) == 1 else cached.pop(c)

  logits_KxH = jnp.zeros((Kp, Hp), jnp.float32)
  for c in chunks:
    ch_C, e_KxC = edges(c)
    m = hmask_H[:, None] & (ch_C < E)[None, :]
    qe_HxC = plgpu.load(qe_ref.at[h_H[:, None], ch_C[None, :]], mask=m, other=0.0)
    logits_KxH += _dot(e_KxC, qe_HxC, 1, 1)
  both = kmask_K[:, None] & hmask_H[None, :]
  bias = plgpu.load(bias_ref.at[k_K[:, None], h_H[None, :]], mask=both, other=0.0)
  # Padded keys get -inf-like logits (exp -> 0); padded heads are finite rows never stored.
  logits_KxH = jnp.where(kmask_K[:, None], scale * logits_KxH + bias, -1e30)
  p_KxH = jnp.exp(logits_KxH - jnp.max(logits_KxH, axis=0)[None, :])
  a_KxH = p_KxH / jnp.sum(p_KxH, axis=0)[None, :]
  plgpu.store(a_ref.at[k_K[:, None], h_H[None, :]], a_KxH.astype(a_ref.dtype), mask=both)
  for c in chunks:
    ch_C, e_KxC = edges(c)
    ebar_HxC = _dot(a_KxH.astype(e_KxC.dtype), e_KxC, 0, 0)
    plgpu.store(ebar_ref.at[h_H[:, None], ch_C[None, :]], ebar_HxC.astype(ebar_ref.dtype),
                mask=hmask_H[:, None] & (ch_C < E)[None, :])


@functools.partial(jax.jit, static_argnames=("scale", "interpret", "num_warps"))
def pallas(qe_HxE, bias_KxH, e_KxE, scale: float = 1.0, *, interpret: bool = False,
           num_warps: int = NUM_WARPS):
  """The kernel on one query; `interpret=True` runs it on any backend (tests)."""
  from jax.experimental import pallas as pl
  from jax.experimental.pallas import triton as plgpu

  (K, H), E = bias_KxH.shape, e_KxE.shape[-1]
  f32 = jnp.promote_types(e_KxE.dtype, jnp.float32)  # float64 only in float64 tests
  return pl.pallas_call(
      functools.partial(_kernel, K=K, H=H, E=E, scale=float(scale)),
      out_shape=(jax.ShapeDtypeStruct((K, H), f32), jax.ShapeDtypeStruct((H, E), f32)),
      compiler_params=None if interpret else plgpu.CompilerParams(num_warps=num_warps, num_stages=1),
      interpret=interpret, name="edge_softmax",
  )(qe_HxE.astype(e_KxE.dtype), bias_KxH.astype(f32), e_KxE)


def implementation() -> str:
  """"pallas" on a GPU, else "reference"; tests patch in "interpret" (the kernel, emulated)."""
  return "pallas" if jax.default_backend() == "gpu" else "reference"


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def edge_softmax(qe_HxE, bias_KxH, e_KxE, scale: float = 1.0):
  """(a (K,H), ebar (H,E)) float32: the kernel on a GPU, `reference` elsewhere (same function)."""
  impl = implementation()
  if impl == "reference":
    return reference(qe_HxE, bias_KxH, e_KxE, scale)
  return pallas(qe_HxE, bias_KxH, e_KxE, scale, interpret=impl == "interpret")


def _fwd(qe, bias, e, scale):
  return edge_softmax(qe, bias, e, scale), (qe, bias, e)


def _bwd(scale, res, g):
  return jax.vjp(lambda *x: reference(*x, scale), *res)[1](g)


edge_softmax.defvjp(_fwd, _bwd)
