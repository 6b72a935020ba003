"""Fused edge-feature attention weights for a batch of queries: a Pallas (Triton) kernel and its
reference.

The factored edge attention of trojax.model.denoiser spends the largest share of 10M's time (its
four largest kernels, 28% of the kernel time in the GPU profile of 2026-12-22) in two contractions
over a block's edge features, each a pass over HBM: the logits (q_h . e_k summed over E) and the
attention-weighted edge mean (sum_k a_kh e_k). This kernel does both, and the softmax between
them, so each edge vector is read from HBM once per block instead of twice.

Several queries a program (`queries`, `stages`). Each query has its own K x E edges, so programs
share nothing; what a program of one query lacks is overlap: it loads its edges, then waits on
them for the dots and the softmax. With Q queries a program runs them in a loop, which Triton
software-pipelines over `stages` (the next query's loads issued while this one computes). The
first version (one query a program) read at 27% of HBM bandwidth on the H100, and a block-
diagonal variant that took 2 queries' slab in one pair of dots ran 0.71x of it and 5 queries
overflowed shared memory. The loop at 4 queries x 3 stages made 10M's sampling 1.14x faster than
XLA's factored order, against 1.11x at one query (docs/BENCHMARKS.md, 2026-12-22). Deeper
pipelines take more shared memory, so `stages` is cut to what fits (`shared_bytes`). Keys, heads and edge channels are
padded to powers of two by masked loads (Triton's tensors must be), so callers pass the model's
own shapes. The edge mean is stored in the edges' dtype (accumulated in float32), as the factored
order's einsum stores it: a float32 edge mean was a sixth of 0.2B's bytes around the call.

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
QUERIES = 4  # queries a program runs, one after another (bench_kernels sweeps it)
STAGES = 3  # Triton's software-pipelining depth over that loop, as deep as shared memory allows
SHARED_BYTES = 232_448  # shared memory a Triton program may take on the H100 and H200 (227 KiB)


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


def shared_bytes(K: int, H: int, E: int, itemsize: int, stages: int, chunk: int | None = None) -> int:
  """The shared memory a program takes at a pipelining depth: stages - 1 copies of the loads
  that feed its dots (the edges once when they are one chunk, else once a pass, and qe) and two
  float32 (keys x chunk) tiles of dot scratch. Fitted to the H100's overflows of 2026-12-22: it
  gives the 352,256 bytes Triton asked for at 0.2B's scene block, 2 stages, exactly, and every
  blocking that ran there fits. An SM has 228 KiB, so a program over half of it runs alone on
  its SM (10M's scene block takes 128 KiB at one stage): `chunk` is the lever on that."""
  Kp, Hp, C = _pow2(K, MIN_DOT), _pow2(H, MIN_DOT), min(CHUNK if chunk is None else chunk, _pow2(E, MIN_DOT))
  n = -(-E // C)
  edge_tiles = 1 if n == 1 else 2 * n  # one chunk stays loaded; wider rows are read once a pass
  per_stage = (edge_tiles * Kp * C + n * Hp * C) * itemsize
  return (stages - 1) * per_stage + 2 * Kp * C * 4


def fit_stages(K: int, H: int, E: int, itemsize: int, stages: int, chunk: int | None = None) -> int:
  """The deepest pipelining up to `stages` whose shared memory fits (1 always does: nothing is
  multi-buffered), so one setting serves every block and preset."""
  while stages > 1 and shared_bytes(K, H, E, itemsize, stages, chunk) > SHARED_BYTES:
    stages -= 1
  return max(1, stages)


def _pow2(n: int, floor: int = 1) -> int:
  return max(floor, 1 << (n - 1).bit_length())


def _dot(x, y, cx: int, cy: int):
  """x . y contracted over x's axis cx and y's axis cy, accumulated in float32 (pl.dot is gone
  from jax 0.12; dot_general lowers to Triton's dot with the transposes it needs)."""
  acc = jnp.promote_types(x.dtype, jnp.float32)
  return jax.lax.dot_general(x, y, (((cx,), (cy,)), ((), ())), preferred_element_type=acc)


def _kernel(qe_ref, bias_ref, e_ref, a_ref, ebar_ref, *, N: int, K: int, H: int, E: int, Q: int,
            chunk: int, scale: float, interpret: bool):
  """One program: queries pid Q .. pid Q + Q - 1 of the flat (N H, E), (N K, H), (N K, E) refs."""
  from jax.experimental import pallas as pl

  def one(i, carry):
    _one_query(pl.program_id(0) * Q + i, qe_ref, bias_ref, e_ref, a_ref, ebar_ref, N=N, K=K, H=H,
               E=E, chunk=chunk, scale=scale)
    return carry

  if Q == 1:
    one(0, None)
  elif interpret:  # interpret mode cannot run a masked load inside a loop (jax 0.9); the same body
    for i in range(Q):
      one(i, None)
  else:  # a loop Triton can pipeline (tests/test_kernels.py lowers it)
    jax.lax.fori_loop(0, Q, one, None)


def _one_query(q, qe_ref, bias_ref, e_ref, a_ref, ebar_ref, *, N, K, H, E, chunk, scale):
  from jax.experimental.pallas import triton as plgpu

  Kp, Hp, C = _pow2(K, MIN_DOT), _pow2(H, MIN_DOT), min(chunk, _pow2(E, MIN_DOT))
  k_K, h_H = jnp.arange(Kp), jnp.arange(Hp)
  kmask_K, hmask_H = (k_K < K) & (q < N), (h_H < H) & (q < N)  # a last program's extra queries
  row_K, row_H = q * K + k_K, q * H + h_H  # this query's rows of the flat edges and queries
  chunks, cached = range(-(-E // C)), {}

  def edges(c):  # (Kp, C), zero where padded; kept when the whole row is one chunk
    if c not in cached:
      ch_C = c * C + jnp.arange(C)
      m = kmask_K[:, None] & (ch_C < E)[None, :]
      cached[c] = (ch_C, plgpu.load(e_ref.at[row_K[:, None], ch_C[None, :]], mask=m, other=0.0))
    return cached[c] if len(chunks) == 1 else cached.pop(c)

  logits_KxH = jnp.zeros((Kp, Hp), jnp.float32)
  for c in chunks:
    ch_C, e_KxC = edges(c)
    m = hmask_H[:, None] & (ch_C < E)[None, :]
    qe_HxC = plgpu.load(qe_ref.at[row_H[:, None], ch_C[None, :]], mask=m, other=0.0)
    logits_KxH += _dot(e_KxC, qe_HxC, 1, 1)
  both = kmask_K[:, None] & hmask_H[None, :]
  bias = plgpu.load(bias_ref.at[row_K[:, None], h_H[None, :]], mask=both, other=0.0)
  # Padded keys get -inf-like logits (exp -> 0); padded heads are finite rows never stored.
  logits_KxH = jnp.where(kmask_K[:, None], scale * logits_KxH + bias, -1e30)
  p_KxH = jnp.exp(logits_KxH - jnp.max(logits_KxH, axis=0)[None, :])
  a_KxH = p_KxH / jnp.sum(p_KxH, axis=0)[None, :]
  plgpu.store(a_ref.at[row_K[:, None], h_H[None, :]], a_KxH.astype(a_ref.dtype), mask=both)
  for c in chunks:
    ch_C, e_KxC = edges(c)
    ebar_HxC = _dot(a_KxH.astype(e_KxC.dtype), e_KxC, 0, 0)
    plgpu.store(ebar_ref.at[row_H[:, None], ch_C[None, :]], ebar_HxC.astype(ebar_ref.dtype),
                mask=hmask_H[:, None] & (ch_C < E)[None, :])


def pallas(qe_NxHxE, bias_NxKxH, e_NxKxE, scale: float = 1.0, *, interpret: bool = False,
           num_warps: int = NUM_WARPS, queries: int | None = None, stages: int | None = None,
           chunk: int | None = None):
  """The kernel on N queries (a (N,K,H) float32, ebar (N,H,E) in the edges' dtype);
  `interpret=True` runs it on any backend (tests). `queries`, `stages` and `chunk` default to
  QUERIES, STAGES and CHUNK as they are at the call (bench_sample sets them); stages are cut to
  what shared memory holds (`fit_stages`)."""
  (N, K, H), E = bias_NxKxH.shape, e_NxKxE.shape[-1]
  Q = max(1, min(N, QUERIES if queries is None else queries))
  chunk = CHUNK if chunk is None else chunk
  if chunk < MIN_DOT or chunk & (chunk - 1):
    raise ValueError(f"edge_softmax: chunk {chunk}: a power of two >= {MIN_DOT} (Triton's tensors)")
  stages = fit_stages(K, H, E, jnp.dtype(e_NxKxE.dtype).itemsize, STAGES if stages is None else stages, chunk)
  return _pallas(qe_NxHxE, bias_NxKxH, e_NxKxE, float(scale), interpret=interpret, num_warps=num_warps,
                 Q=Q, stages=stages, chunk=chunk)


@functools.partial(jax.jit, static_argnames=("scale", "interpret", "num_warps", "Q", "stages", "chunk"))
def _pallas(qe_NxHxE, bias_NxKxH, e_NxKxE, scale, *, interpret, num_warps, Q, stages, chunk):
  from jax.experimental import pallas as pl
  from jax.experimental.pallas import triton as plgpu

  (N, K, H), E = bias_NxKxH.shape, e_NxKxE.shape[-1]
  dt, f32 = e_NxKxE.dtype, jnp.promote_types(e_NxKxE.dtype, jnp.float32)  # float64 in tests
  a, ebar = pl.pallas_call(
      functools.partial(_kernel, N=N, K=K, H=H, E=E, Q=Q, chunk=chunk, scale=scale, interpret=interpret),
      out_shape=(jax.ShapeDtypeStruct((N * K, H), f32), jax.ShapeDtypeStruct((N * H, E), dt)),
      grid=(-(-N // Q),),
      compiler_params=None if interpret else plgpu.CompilerParams(num_warps=num_warps, num_stages=stages),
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
