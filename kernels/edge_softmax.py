"""Fused edge-feature attention weights for a batch of queries: a Pallas (Triton) kernel and its
reference.

The factored edge attention of trojax.model.denoiser spends the largest share of 10M's time (its
four largest kernels, 28% of the kernel time in the GPU profile of 2026-12-22) in two contractions
over a block's edge features, each a pass over HBM: the logits (q_h . e_k summed over E) and the
attention-weighted edge mean (sum_k a_kh e_k). This kernel does both, and the softmax between
them, so each edge vector is read from HBM once per block instead of twice.

Several queries a program (`rows`). Each query has its own K x E edges, stored one after another,
so Q queries are one contiguous (Q K, E) slab. A program loads that slab whole and takes both
contractions as single 2-D dots against all Q queries' (Q H, E) rows at once, then keeps the
block diagonal: a key row of query i gets no weight (-inf logit) in a head column of query j != i.
The off-diagonal products are wasted tensor-core work (Q times the useful), which the tensor cores
have to spare on a memory-bound kernel, and the slab fills the rows a dot wants (K = 50 pads to 64
alone, while 5 x 50 = 250 pads to 256). One query a program (the first version, rows=64 at K = 50)
read at only 27% of HBM bandwidth on the H100 (docs/BENCHMARKS.md, 2026-12-22): its loads were too
small to hide their latency. Keys, heads and edge channels are padded to powers of two by masked
loads (Triton's tensors must be), so callers pass the model's own shapes. The edge mean is stored
in the edges' dtype (accumulated in float32), as the factored order's einsum stores it: a float32
edge mean was a sixth of 0.2B's bytes around the call.

Batched over a leading axis of queries (the links of one graph); vmap over grasps at the edge,
which becomes the kernel's outer grid axis. `edge_softmax` runs the kernel on a GPU and the
reference elsewhere (`implementation`); its gradient is the reference's (training does not need
the kernel).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

MIN_DOT = 16  # Triton's tl.dot needs every dimension >= 16
CHUNK = 256  # edge channels a program holds at once; wider edges are swept in chunks
NUM_WARPS = 4  # Triton warps per program
ROWS = 256  # key rows a program takes (Q = ROWS // K queries), before padding to a power of two
COLS = 64  # head columns a program takes (Q <= COLS // H): bounds the dots' wasted columns


def reference(qe_HxE, bias_KxH, e_KxE, scale: float = 1.0):
  """One query: softmax_k(bias + scale * qe . e) and the weights' mean edge: a (K,H) float32,
  ebar (H,E) in the edges' dtype.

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
  return a_KxH, ebar_HxE.astype(e_KxE.dtype)


def _pow2(n: int, floor: int = 1) -> int:
  return max(floor, 1 << (n - 1).bit_length())


def queries_per_program(N: int, K: int, H: int, rows: int = ROWS) -> int:
  """Q: as many of the N queries as fill `rows` key rows and COLS head columns, at least one."""
  return max(1, min(N, rows // K, max(1, COLS // H)))


def _dot(x, y, cx: int, cy: int):
  """x . y contracted over x's axis cx and y's axis cy, accumulated in float32 (pl.dot is gone
  from jax 0.12; dot_general lowers to Triton's dot with the transposes it needs)."""
  acc = jnp.promote_types(x.dtype, jnp.float32)
  return jax.lax.dot_general(x, y, (((cx,), (cy,)), ((), ())), preferred_element_type=acc)


def _kernel(qe_ref, bias_ref, e_ref, a_ref, ebar_ref, *, N: int, K: int, H: int, E: int, Q: int,
            chunk: int, scale: float):
  """One program: queries q0 .. q0 + Q - 1. Refs are the flat (N H, E), (N K, H), (N K, E)
  arrays; row r of the slab is key r % K of query r // K, column c is head c % H of query c // H."""
  from jax.experimental import pallas as pl
  from jax.experimental.pallas import triton as plgpu

  R, Cp, C = _pow2(Q * K, MIN_DOT), _pow2(Q * H, MIN_DOT), min(chunk, _pow2(E, MIN_DOT))
  q0 = pl.program_id(0) * Q
  r_R, c_C = jnp.arange(R), jnp.arange(Cp)
  rq_R, cq_C, h_C = jax.lax.div(r_R, K), jax.lax.div(c_C, H), jax.lax.rem(c_C, H)
  rmask_R = (r_R < Q * K) & (q0 + rq_R < N)
  cmask_C = (c_C < Q * H) & (q0 + cq_C < N)
  row_R, col_C = q0 * K + r_R, q0 * H + c_C  # rows of the flat edges and of the flat queries
  chunks, cached = range(-(-E // C)), {}

  def edges(c):  # (R, C), zero where padded; kept when the whole row is one chunk
    if c not in cached:
      ch = c * C + jnp.arange(C)
      m = rmask_R[:, None] & (ch < E)[None, :]
      cached[c] = (ch, plgpu.load(e_ref.at[row_R[:, None], ch[None, :]], mask=m, other=0.0))
    return cached[c] if len(chunks) == 1 else cached.pop(c)

  logits_RxC = jnp.zeros((R, Cp), jnp.float32)
  for c in chunks:
    ch, e_RxCh = edges(c)
    m = cmask_C[:, None] & (ch < E)[None, :]
    qe_CxCh = plgpu.load(qe_ref.at[col_C[:, None], ch[None, :]], mask=m, other=0.0)
    logits_RxC += _dot(e_RxCh, qe_CxCh, 1, 1)
  # The block diagonal: key rows of a column's own query. Elsewhere a -inf-like logit (exp -> 0),
  # so the softmax over each column is its query's alone and the edge mean's dot sums its keys.
  live = (rq_R[:, None] == cq_C[None, :]) & rmask_R[:, None] & cmask_C[None, :]
  bias = plgpu.load(bias_ref.at[row_R[:, None], h_C[None, :]], mask=live, other=0.0)
  logits_RxC = jnp.where(live, scale * logits_RxC + bias, -1e30)
  p_RxC = jnp.exp(logits_RxC - jnp.max(logits_RxC, axis=0)[None, :])
  a_RxC = p_RxC / jnp.sum(p_RxC, axis=0)[None, :]  # padded columns: finite rows never stored
  h_H = jnp.arange(_pow2(H))
  plgpu.store(a_ref.at[row_R[:, None], h_H[None, :]], _own_heads(a_RxC, live, h_C, h_H, H).astype(a_ref.dtype),
              mask=rmask_R[:, None] & (h_H < H)[None, :])
  for c in chunks:
    ch, e_RxCh = edges(c)
    ebar_CxCh = _dot(a_RxC.astype(e_RxCh.dtype), e_RxCh, 0, 0)
    plgpu.store(ebar_ref.at[col_C[:, None], ch[None, :]], ebar_CxCh.astype(ebar_ref.dtype),
                mask=cmask_C[:, None] & (ch < E)[None, :])


def _own_heads(a_RxC, live_RxC, h_C, h_H, H: int):
  """(R, Hp): each key row's weights in its own query's H columns, moved to columns 0..H-1.
  Storing the (R, Cp) block whole would write each (row, head) once per query, masked all but
  once: harmless on a GPU, but interpret mode's masked store is a read-select-scatter whose
  duplicate addresses race."""
  out = jnp.zeros((a_RxC.shape[0], h_H.shape[0]), a_RxC.dtype)
  for h in range(H):
    a_R = jnp.sum(jnp.where(live_RxC & (h_C == h)[None, :], a_RxC, 0.0), axis=1)
    out = jnp.where((h_H == h)[None, :], a_R[:, None], out)
  return out


@functools.partial(jax.jit, static_argnames=("scale", "interpret", "num_warps", "rows", "chunk"))
def pallas(qe_NxHxE, bias_NxKxH, e_NxKxE, scale: float = 1.0, *, interpret: bool = False,
           num_warps: int = NUM_WARPS, rows: int = ROWS, chunk: int = CHUNK):
  """The kernel on N queries (a (N,K,H) float32, ebar (N,H,E) in the edges' dtype);
  `interpret=True` runs it on any backend (tests)."""
  from jax.experimental import pallas as pl
  from jax.experimental.pallas import triton as plgpu

  (N, K, H), E = bias_NxKxH.shape, e_NxKxE.shape[-1]
  Q = queries_per_program(N, K, H, rows)
  dt, f32 = e_NxKxE.dtype, jnp.promote_types(e_NxKxE.dtype, jnp.float32)  # float64 in tests
  a, ebar = pl.pallas_call(
      functools.partial(_kernel, N=N, K=K, H=H, E=E, Q=Q, chunk=chunk, scale=float(scale)),
      out_shape=(jax.ShapeDtypeStruct((N * K, H), f32), jax.ShapeDtypeStruct((N * H, E), dt)),
      grid=(-(-N // Q),),
      compiler_params=None if interpret else plgpu.CompilerParams(num_warps=num_warps, num_stages=1),
      interpret=interpret, name="edge_softmax",
  )(qe_NxHxE.astype(dt).reshape(N * H, E), bias_NxKxH.astype(f32).reshape(N * K, H),
    e_NxKxE.reshape(N * K, E))
  return a.reshape(N, K, H), ebar.reshape(N, H, E)


def implementation() -> str:
  """"pallas" on a GPU, else "reference"; tests patch in "interpret" (the kernel, emulated)."""
  return "pallas" if jax.default_backend() == "gpu" else "reference"


def _reference_batch(qe, bias, e, scale):
  return jax.vmap(lambda *x: reference(*x, scale))(qe, bias, e)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def edge_softmax(qe_NxHxE, bias_NxKxH, e_NxKxE, scale: float = 1.0):
  """N queries: (a (N,K,H) float32, ebar (N,H,E) in the edges' dtype), the kernel on a GPU and
  `reference` (vmapped) elsewhere: the same function."""
  impl = implementation()
  if impl == "reference":
    return _reference_batch(qe_NxHxE, bias_NxKxH, e_NxKxE, scale)
  return pallas(qe_NxHxE, bias_NxKxH, e_NxKxE, scale, interpret=impl == "interpret")


def _fwd(qe, bias, e, scale):
  return edge_softmax(qe, bias, e, scale), (qe, bias, e)


def _bwd(scale, res, g):
  return jax.vjp(lambda *x: _reference_batch(*x, scale), *res)[1](g)


edge_softmax.defvjp(_fwd, _bwd)
