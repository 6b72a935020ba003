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
pipelines take more shared memory, so `stages` is cut to what fits (`shared_bytes`). Keys, heads
and edge channels are padded to powers of two by masked loads (Triton's tensors must be), so
callers pass the model's own shapes. The edge mean is stored in the edges' dtype (accumulated in
float32), as the factored order's einsum stores it: a float32 edge mean was a sixth of 0.2B's
bytes around the call.

The keys may come in segments, each its own edge array (the scene block's object and
environment edges come from two MLPs): the softmax spans them all, so the model never copies
them into one tensor (that concatenation was a pass over the scene edges a DDIM step, 6.6-8.2% of
10M's kernel time in the profile of 2026-12-22).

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


def shared_bytes(K, H: int, E: int, itemsize: int, stages: int, chunk: int | None = None) -> int:
  """The shared memory a program takes at a pipelining depth (K: the keys, or each segment's):
  stages - 1 copies of the loads that feed its dots (the edges once when they are one chunk,
  else once a pass, and qe) and two float32 (keys x chunk) tiles of dot scratch. Fitted to the
  H100's overflows of 2026-12-22: it gives the 352,256 bytes Triton asked for at 0.2B's scene
  block, 2 stages, exactly, and every blocking that ran there fits. An SM has 228 KiB, so a
  program over half of it runs alone on its SM (10M's scene block takes 128 KiB at one stage):
  `chunk` is the lever on that."""
  Kp = sum(_pow2(k, MIN_DOT) for k in (K if isinstance(K, (tuple, list)) else (K,)))  # per segment
  Hp, C = _pow2(H, MIN_DOT), min(CHUNK if chunk is None else chunk, _pow2(E, MIN_DOT))
  n = -(-E // C)
  edge_tiles = 1 if n == 1 else 2 * n  # one chunk stays loaded; wider rows are read once a pass
  per_stage = (edge_tiles * Kp * C + n * Hp * C) * itemsize
  return (stages - 1) * per_stage + 2 * Kp * C * 4


def fit_stages(K, H: int, E: int, itemsize: int, stages: int, chunk: int | None = None) -> int:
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


def _kernel(qe_ref, bias_ref, *refs, N: int, Ks: tuple, H: int, E: int, Q: int, chunk: int,
            scale: float, interpret: bool):
  """One program: queries pid Q .. pid Q + Q - 1 of the flat (N H, E) queries, (N K, H) bias and
  one (N K_s, E) edge ref per segment (refs: the segments', then a's and ebar's)."""
  from jax.experimental import pallas as pl

  *e_refs, a_ref, ebar_ref = refs

  def one(i, carry):
    _one_query(pl.program_id(0) * Q + i, qe_ref, bias_ref, e_refs, a_ref, ebar_ref, N=N, Ks=Ks, H=H,
               E=E, chunk=chunk, scale=scale)
    return carry

  if Q == 1:
    one(0, None)
  elif interpret:  # interpret mode cannot run a masked load inside a loop (jax 0.9); the same body
    for i in range(Q):
      one(i, None)
  else:  # a loop Triton can pipeline (tests/test_kernels.py lowers it)
    jax.lax.fori_loop(0, Q, one, None)


def _one_query(q, qe_ref, bias_ref, e_refs, a_ref, ebar_ref, *, N, Ks, H, E, chunk, scale):
  """Query q: logits and softmax over every segment's keys together, then the edge mean summed
  over the segments, chunk by chunk of edge channels."""
  from jax.experimental.pallas import triton as plgpu

  K, Hp, C = sum(Ks), _pow2(H, MIN_DOT), min(chunk, _pow2(E, MIN_DOT))
  h_H = jnp.arange(Hp)
  hmask_H, row_H = (h_H < H) & (q < N), q * H + h_H  # a last program's extra queries are masked
  segs, offset = [], 0  # (keys (Kp,), key mask, rows of the segment's edges, rows of bias and a)
  for Ki in Ks:
    k = jnp.arange(_pow2(Ki, MIN_DOT))
    segs.append((k, (k < Ki) & (q < N), q * Ki + k, q * K + offset + k))
    offset += Ki
  chunks, cached = range(-(-E // C)), {}

  def edges(i, c):  # segment i's (Kp, C), zero where padded; kept when the row is one chunk
    if (i, c) not in cached:
      _, kmask, rows, _ = segs[i]
      ch_C = c * C + jnp.arange(C)
      m = kmask[:, None] & (ch_C < E)[None, :]
      cached[i, c] = plgpu.load(e_refs[i].at[rows[:, None], ch_C[None, :]], mask=m, other=0.0)
    return cached[i, c] if len(chunks) == 1 else cached.pop((i, c))

  logits = [jnp.zeros((len(k), Hp), jnp.float32) for k, *_ in segs]
  for c in chunks:
    ch_C = c * C + jnp.arange(C)
    m = hmask_H[:, None] & (ch_C < E)[None, :]
    qe_HxC = plgpu.load(qe_ref.at[row_H[:, None], ch_C[None, :]], mask=m, other=0.0)
    logits = [l + _dot(edges(i, c), qe_HxC, 1, 1) for i, l in enumerate(logits)]
  a = segment_softmax(logits, [(kmask, rows) for _, kmask, _, rows in segs], bias_ref, a_ref, h_H,
                      hmask_H, scale)
  for c in chunks:
    ch_C = c * C + jnp.arange(C)
    ebar_HxC = sum(_dot(a_KxH.astype(e_refs[i].dtype), edges(i, c), 0, 0) for i, a_KxH in enumerate(a))
    plgpu.store(ebar_ref.at[row_H[:, None], ch_C[None, :]], ebar_HxC.astype(ebar_ref.dtype),
                mask=hmask_H[:, None] & (ch_C < E)[None, :])


def segment_softmax(logits, segs, bias_ref, a_ref, h_H, hmask_H, scale: float) -> list:
  """Inside a kernel: each key segment's (Kp, Hp) edge logits, scaled and added to their rows of
  the node bias, then one softmax over every segment's keys together, stored into a_ref and
  returned per segment. `segs`: each segment's (key mask, rows of bias and a). Shared by this
  module's kernel and kernels/edge_mlp_softmax.py's."""
  from jax.experimental.pallas import triton as plgpu

  logits = list(logits)
  for i, (kmask, rows) in enumerate(segs):
    both = kmask[:, None] & hmask_H[None, :]
    bias = plgpu.load(bias_ref.at[rows[:, None], h_H[None, :]], mask=both, other=0.0)
    # Padded keys get -inf-like logits (exp -> 0); padded heads are finite rows never stored.
    logits[i] = jnp.where(kmask[:, None], scale * logits[i] + bias, -1e30)
  top_H = functools.reduce(jnp.maximum, [jnp.max(l, axis=0) for l in logits])
  p = [jnp.exp(l - top_H[None, :]) for l in logits]
  total_H = sum(jnp.sum(x, axis=0) for x in p)
  a = [x / total_H[None, :] for x in p]
  for (kmask, rows), a_KxH in zip(segs, a):
    plgpu.store(a_ref.at[rows[:, None], h_H[None, :]], a_KxH.astype(a_ref.dtype),
                mask=kmask[:, None] & hmask_H[None, :])
  return a


def segments(e, bias_NxKxH) -> tuple:
  """The edges as a tuple of (N, K_s, E) segments whose keys, in order, are bias's K; an array
  is one segment. Raises ValueError naming what does not fit."""
  segs = tuple(e) if isinstance(e, (tuple, list)) else (e,)
  (N, K, _) = bias_NxKxH.shape
  if not segs or any(x.ndim != 3 or x.shape[0] != N or x.shape[2] != segs[0].shape[2] for x in segs):
    raise ValueError(f"edge_softmax: edges {[x.shape for x in segs]}: expected (N={N}, K_s, E) "
                     "segments of one width")
  if sum(x.shape[1] for x in segs) != K:
    raise ValueError(f"edge_softmax: edge segments of {[x.shape[1] for x in segs]} keys for bias's {K}")
  return segs


def pallas(qe_NxHxE, bias_NxKxH, e_NxKxE, scale: float = 1.0, *, interpret: bool = False,
           num_warps: int = NUM_WARPS, queries: int | None = None, stages: int | None = None,
           chunk: int | None = None):
  """The kernel on N queries (a (N,K,H) float32, ebar (N,H,E) in the edges' dtype); the edges
  an (N,K,E) array or a tuple of key segments (`segments`: the scene block's object and
  environment edges, never concatenated). `interpret=True` runs it on any backend (tests).
  `queries`, `stages` and `chunk` default to QUERIES, STAGES and CHUNK as they are at the call
  (bench_sample sets them); stages are cut to what shared memory holds (`fit_stages`)."""
  segs = segments(e_NxKxE, bias_NxKxH)
  (N, _, H), E, Ks = bias_NxKxH.shape, segs[0].shape[-1], tuple(x.shape[1] for x in segs)
  Q = max(1, min(N, QUERIES if queries is None else queries))
  chunk = CHUNK if chunk is None else chunk
  if chunk < MIN_DOT or chunk & (chunk - 1):
    raise ValueError(f"edge_softmax: chunk {chunk}: a power of two >= {MIN_DOT} (Triton's tensors)")
  stages = fit_stages(Ks, H, E, jnp.dtype(segs[0].dtype).itemsize, STAGES if stages is None else stages, chunk)
  return _pallas(qe_NxHxE, bias_NxKxH, segs, float(scale), interpret=interpret, num_warps=num_warps,
                 Q=Q, stages=stages, chunk=chunk)


@functools.partial(jax.jit, static_argnames=("scale", "interpret", "num_warps", "Q", "stages", "chunk"))
def _pallas(qe_NxHxE, bias_NxKxH, segs, scale, *, interpret, num_warps, Q, stages, chunk):
  from jax.experimental import pallas as pl
  from jax.experimental.pallas import triton as plgpu

  (N, K, H), E, Ks = bias_NxKxH.shape, segs[0].shape[-1], tuple(x.shape[1] for x in segs)
  dt, f32 = segs[0].dtype, jnp.promote_types(segs[0].dtype, jnp.float32)  # float64 in tests
  a, ebar = pl.pallas_call(
      functools.partial(_kernel, N=N, Ks=Ks, H=H, E=E, Q=Q, chunk=chunk, scale=scale, interpret=interpret),
      out_shape=(jax.ShapeDtypeStruct((N * K, H), f32), jax.ShapeDtypeStruct((N * H, E), dt)),
      grid=(-(-N // Q),),
      compiler_params=None if interpret else plgpu.CompilerParams(num_warps=num_warps, num_stages=stages),
      interpret=interpret, name="edge_softmax",
  )(qe_NxHxE.astype(dt).reshape(N * H, E), bias_NxKxH.astype(f32).reshape(N * K, H),
    *(x.astype(dt).reshape(N * x.shape[1], E) for x in segs))
  return a.reshape(N, K, H), ebar.reshape(N, H, E)


def implementation() -> str:
  """"pallas" on a GPU, else "reference"; tests patch in "interpret" (the kernel, emulated)."""
  return "pallas" if jax.default_backend() == "gpu" else "reference"


def _reference_batch(qe, bias, e, scale):
  segs = segments(e, bias)
  e = segs[0] if len(segs) == 1 else jnp.concatenate(segs, axis=1)  # the reference may copy
  return jax.vmap(lambda *x: reference(*x, scale))(qe, bias, e)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def edge_softmax(qe_NxHxE, bias_NxKxH, e_NxKxE, scale: float = 1.0):
  """N queries: (a (N,K,H) float32, ebar (N,H,E) in the edges' dtype), the kernel on a GPU and
  `reference` (vmapped) elsewhere: the same function. The edges are an (N,K,E) array or a tuple
  of (N,K_s,E) key segments (`segments`)."""
  impl = implementation()
  if impl == "reference":
    return _reference_batch(qe_NxHxE, bias_NxKxH, e_NxKxE, scale)
  return pallas(qe_NxHxE, bias_NxKxH, e_NxKxE, scale, interpret=impl == "interpret")


def _fwd(qe, bias, e, scale):
  return edge_softmax(qe, bias, e, scale), (qe, bias, e)


def _bwd(scale, res, g):
  return jax.vjp(lambda *x: _reference_batch(*x, scale), *res)[1](g)


edge_softmax.defvjp(_fwd, _bwd)
