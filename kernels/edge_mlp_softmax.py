"""Edge-feature attention weights with the edge MLP inside: a Pallas (Triton) kernel and its
reference, for the denoiser's "fused_mlp" order.

In the folded orders (trojax.model.denoiser.fold_layers) attention reads the edge MLP's hidden
layer h = silu(r W1 + b1), with r the 10 raw numbers of an edge (graph.edges), instead of the
MLP's output. h is cheap to make (10 multiply-adds a channel) and expensive to move: written and
read back it is a block's largest HBM traffic (2 E bytes an edge, against 40 for r). This kernel
makes h on chip, once a block, from r and W1: for each query it forms its keys' h chunk by chunk
of channels, the logits sum_s qe_s . h_s (each edge kind s has its own folded query qe_s), the
softmax over every kind's keys together, and each kind's attention-weighted mean hidden edge
hbar_s = sum_k a_k h_k. No edge tensor passes through HBM; what does is r, the weights, the
(K,H) logits' bias and the outputs.

Laid out as kernels/edge_softmax.py (whose notes on queries a program, stages and padding hold
here): Q queries a program in a loop Triton can pipeline, keys, heads, channels and r's 10
numbers padded to powers of two (>= 16, tl.dot's least) by masked loads. Padded keys get zero
weight, so their h (silu(b1), not 0) adds nothing; padded channels have zero W1 and b1, so their h
is 0. h is made in float32 and rounded to the queries' dtype before its dots, as the folded
order's bf16 matmul rounds it.

`edge_mlp_softmax` runs the kernel on a GPU and `reference` (vmapped) elsewhere; its gradient is
the reference's.

Measured (one H200, 2026-12-24; docs/BENCHMARKS.md): it agrees with "factored" to 1.0% (10M) and
1.4% (0.2B) of the largest output in bf16, but it is slower than kernels/edge_softmax.py's
"fused" order: 10M's forward takes 1.20x fused's time, and 0.2B's 2.31x. So taking the edges off
HBM did not pay for the work moved on chip. The folded order makes an edge's h once a forward;
this kernel makes it in every layer's block that reads that kind of edge, `layers` times (4 for
10M, 8 for 0.2B), and twice there where a row is more than one chunk (0.2B's 768 channels): once
for the logits, once for the mean. Its first layer is a dot with 10 inputs padded to 16. Per
query the other dots are (keys x chunk) @ (chunk x heads), with 4 or 12 heads padded to 16.
Edges belong to (query, key) pairs, so each query's h is its own, and stacking queries cannot
widen those dots. No profile has split the time among these yet.
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp

from kernels.edge_softmax import MIN_DOT, SHARED_BYTES, _dot, _pow2, segment_softmax

CHUNK = 256  # hidden channels a program holds at once
NUM_WARPS = 4
QUERIES = 4
STAGES = 2


def hidden(r_KxR, w_RxE, b_E, dtype):
  """silu(r W1 + b1), made in float32 and rounded to `dtype` (the kernel's arithmetic)."""
  f32 = jnp.promote_types(dtype, jnp.float32)
  z = jnp.einsum("kr,re->ke", r_KxR.astype(dtype), w_RxE.astype(dtype), preferred_element_type=f32)
  z = z + b_E.astype(f32)[None]
  return jax.nn.silu(z).astype(dtype)


def attend(qe, bias_KxH, h, scale: float = 1.0):
  """One query over hidden edges already made. qe: a tuple of (H,E) folded queries, one per edge
  kind (key segment); h: each segment's (K_s,E) hidden edges. Returns a (K,H) float32 (softmax
  over all keys of bias + scale sum_s qe_s . h_s) and a tuple of (H,E) hbar_s in qe's dtype. The
  "folded" order runs this on the hidden layer XLA made (trojax.model.denoiser)."""
  dt = qe[0].dtype
  f32 = jnp.promote_types(dt, jnp.float32)
  edge_KxH = jnp.concatenate([jnp.einsum("he,ke->kh", q, x, preferred_element_type=f32)
                              for q, x in zip(qe, h)], axis=0)
  a_KxH = jax.nn.softmax(bias_KxH.astype(f32) + float(scale) * edge_KxH, axis=0)
  starts = [0, *itertools.accumulate(x.shape[0] for x in h)]
  hbar = tuple(jnp.einsum("kh,ke->he", a_KxH[lo:hi].astype(dt), x, preferred_element_type=f32).astype(dt)
               for lo, hi, x in zip(starts, starts[1:], h))
  return a_KxH, hbar


def reference(qe, bias_KxH, r, w, b, scale: float = 1.0):
  """One query, the kernel's function: `attend` over the hidden edges made from each segment's
  (K_s,R) raw edges r and its MLP's first layer w (R,E), b (E,)."""
  return attend(qe, bias_KxH, [hidden(*x, qe[0].dtype) for x in zip(r, w, b)], scale)


def shared_bytes(Ks, H: int, E: int, R: int, itemsize: int, stages: int, chunk: int = CHUNK) -> int:
  """An upper bound on a program's shared memory: stages - 1 copies of its loads (each segment's
  r, and a chunk's W1, b1 and qe per segment and chunk), h kept whole when it is one chunk, and
  two float32 (keys x chunk) tiles of dot scratch (as edge_softmax.shared_bytes, whose fit to the
  H100's overflows this follows; not yet checked against one)."""
  Kp = [_pow2(k, MIN_DOT) for k in Ks]
  Hp, Rp, C = _pow2(H, MIN_DOT), _pow2(R, MIN_DOT), min(chunk, _pow2(E, MIN_DOT))
  n, S = -(-E // C), len(Ks)
  per_stage = (sum(Kp) * Rp + n * S * (Rp * C + Hp * C)) * itemsize + n * S * C * 4
  kept = sum(Kp) * C * itemsize if n == 1 else 0
  return (stages - 1) * per_stage + kept + 2 * sum(Kp) * C * 4


def fit_stages(Ks, H, E, R, itemsize, stages, chunk=CHUNK) -> int:
  while stages > 1 and shared_bytes(Ks, H, E, R, itemsize, stages, chunk) > SHARED_BYTES:
    stages -= 1
  return max(1, stages)


def _kernel(*refs, S: int, N: int, Ks: tuple, H: int, E: int, R: int, Q: int, chunk: int,
            scale: float, interpret: bool):
  """One program: queries pid Q .. pid Q + Q - 1. refs: S qe (N H, E), bias (N K, H), S r
  (N K_s, R), S w (R, E), S b (E,), then a (N K, H) and S hbar (N H, E)."""
  from jax.experimental import pallas as pl

  sizes = (S, 1, S, S, S, 1, S)  # as pallas_call passes them: inputs, then outputs
  ends = [sum(sizes[:i + 1]) for i in range(len(sizes))]
  qe, (bias,), r, w, b, (a,), hbar = (refs[e - n:e] for n, e in zip(sizes, ends))

  def one(i, carry):
    _one_query(pl.program_id(0) * Q + i, qe, bias, r, w, b, a, hbar, N=N, Ks=Ks, H=H, E=E, R=R,
               chunk=chunk, scale=scale)
    return carry

  if Q == 1:
    one(0, None)
  elif interpret:  # interpret mode cannot run a masked load inside a loop (jax 0.9)
    for i in range(Q):
      one(i, None)
  else:
    jax.lax.fori_loop(0, Q, one, None)


def _one_query(q, qe_refs, bias_ref, r_refs, w_refs, b_refs, a_ref, hbar_refs, *, N, Ks, H, E, R,
               chunk, scale):
  from jax.experimental.pallas import triton as plgpu

  dt = qe_refs[0].dtype
  K, Hp, Rp, C = sum(Ks), _pow2(H, MIN_DOT), _pow2(R, MIN_DOT), min(chunk, _pow2(E, MIN_DOT))
  h_H, r_R = jnp.arange(Hp), jnp.arange(Rp)
  hmask_H, row_H = (h_H < H) & (q < N), q * H + h_H
  segs, offset = [], 0  # (key mask, the segment's r rows, rows of bias and a)
  for Ki in Ks:
    k = jnp.arange(_pow2(Ki, MIN_DOT))
    segs.append(((k < Ki) & (q < N), q * Ki + k, q * K + offset + k))
    offset += Ki
  r_tiles = [plgpu.load(r_refs[i].at[rows[:, None], r_R[None, :]],
                        mask=kmask[:, None] & (r_R < R)[None, :], other=0.0)
             for i, (kmask, rows, _) in enumerate(segs)]
  chunks, cached = range(-(-E // C)), {}

  def hid(i, c):  # segment i's (Kp, C) hidden edges, made on chip; kept when the row is one chunk
    if (i, c) not in cached:
      ch_C = c * C + jnp.arange(C)
      w_RxC = plgpu.load(w_refs[i].at[r_R[:, None], ch_C[None, :]],
                         mask=(r_R < R)[:, None] & (ch_C < E)[None, :], other=0.0)
      b_C = plgpu.load(b_refs[i].at[ch_C], mask=ch_C < E, other=0.0)
      z = _dot(r_tiles[i], w_RxC, 1, 0) + b_C[None, :]
      cached[i, c] = (z / (1.0 + jnp.exp(-z))).astype(dt)  # silu
    return cached[i, c] if len(chunks) == 1 else cached.pop((i, c))

  logits = [jnp.zeros((len(rows), Hp), jnp.float32) for _, rows, _ in segs]
  for c in chunks:
    ch_C = c * C + jnp.arange(C)
    m = hmask_H[:, None] & (ch_C < E)[None, :]
    for i in range(len(segs)):
      qe_HxC = plgpu.load(qe_refs[i].at[row_H[:, None], ch_C[None, :]], mask=m, other=0.0)
      logits[i] = logits[i] + _dot(hid(i, c), qe_HxC, 1, 1)
  a = segment_softmax(logits, [(kmask, rows) for kmask, _, rows in segs], bias_ref, a_ref, h_H,
                      hmask_H, scale)
  for c in chunks:
    ch_C = c * C + jnp.arange(C)
    for i, a_KxH in enumerate(a):
      hbar_HxC = _dot(a_KxH.astype(dt), hid(i, c), 0, 0)
      plgpu.store(hbar_refs[i].at[row_H[:, None], ch_C[None, :]], hbar_HxC.astype(dt),
                  mask=hmask_H[:, None] & (ch_C < E)[None, :])


def _check(qe, bias_NxKxH, r, w, b) -> None:
  """Raises ValueError naming what does not fit."""
  N, K, H = bias_NxKxH.shape
  if not (len(qe) == len(r) == len(w) == len(b) >= 1):
    raise ValueError(f"edge_mlp_softmax: {len(qe)} qe, {len(r)} r, {len(w)} w, {len(b)} b: one of each per key segment")
  E, R = w[0].shape[1], w[0].shape[0]
  for i, (q, x, wi, bi) in enumerate(zip(qe, r, w, b)):
    if q.shape != (N, H, E) or x.ndim != 3 or x.shape[0] != N or x.shape[2] != R or wi.shape != (R, E) \
        or bi.shape != (E,):
      raise ValueError(f"edge_mlp_softmax: segment {i}: qe {q.shape}, r {x.shape}, w {wi.shape}, b {bi.shape}; "
                       f"expected ({N}, {H}, E), ({N}, K_s, R), (R, E), (E,) with E={E}, R={R}")
  if sum(x.shape[1] for x in r) != K:
    raise ValueError(f"edge_mlp_softmax: segments of {[x.shape[1] for x in r]} keys for bias's {K}")


def pallas(qe, bias_NxKxH, r, w, b, scale: float = 1.0, *, interpret: bool = False,
           num_warps: int = NUM_WARPS, queries: int | None = None, stages: int | None = None,
           chunk: int | None = None):
  """The kernel on N queries: a (N,K,H) float32 and a tuple of (N,H,E) hbar_s in qe's dtype.
  qe, r, w, b are tuples over the key segments (`reference`); `interpret=True` runs it anywhere."""
  qe, r, w, b = (tuple(x) for x in (qe, r, w, b))
  _check(qe, bias_NxKxH, r, w, b)
  (N, _, H), (R, E) = bias_NxKxH.shape, w[0].shape
  Ks = tuple(x.shape[1] for x in r)
  Q = max(1, min(N, QUERIES if queries is None else queries))
  chunk = CHUNK if chunk is None else chunk
  if chunk < MIN_DOT or chunk & (chunk - 1):
    raise ValueError(f"edge_mlp_softmax: chunk {chunk}: a power of two >= {MIN_DOT} (Triton's tensors)")
  itemsize = jnp.dtype(qe[0].dtype).itemsize
  stages = fit_stages(Ks, H, E, R, itemsize, STAGES if stages is None else stages, chunk)
  return _pallas(qe, bias_NxKxH, r, w, b, float(scale), interpret=interpret, num_warps=num_warps,
                 Q=Q, stages=stages, chunk=chunk)


@functools.partial(jax.jit, static_argnames=("scale", "interpret", "num_warps", "Q", "stages", "chunk"))
def _pallas(qe, bias_NxKxH, r, w, b, scale, *, interpret, num_warps, Q, stages, chunk):
  from jax.experimental import pallas as pl
  from jax.experimental.pallas import triton as plgpu

  (N, K, H), (R, E), S = bias_NxKxH.shape, w[0].shape, len(qe)
  Ks = tuple(x.shape[1] for x in r)
  dt, f32 = qe[0].dtype, jnp.promote_types(qe[0].dtype, jnp.float32)
  a, *hbar = pl.pallas_call(
      functools.partial(_kernel, S=S, N=N, Ks=Ks, H=H, E=E, R=R, Q=Q, chunk=chunk, scale=scale,
                        interpret=interpret),
      out_shape=(jax.ShapeDtypeStruct((N * K, H), f32),
                 *(jax.ShapeDtypeStruct((N * H, E), dt) for _ in range(S))),
      grid=(-(-N // Q),),
      compiler_params=None if interpret else plgpu.CompilerParams(num_warps=num_warps, num_stages=stages),
      interpret=interpret, name="edge_mlp_softmax",
  )(*(x.astype(dt).reshape(N * H, E) for x in qe), bias_NxKxH.astype(f32).reshape(N * K, H),
    *(x.astype(dt).reshape(N * x.shape[1], R) for x in r), *(x.astype(dt) for x in w),
    *(x.astype(f32) for x in b))
  return a.reshape(N, K, H), tuple(x.reshape(N, H, E) for x in hbar)


def implementation() -> str:
  """"pallas" on a GPU, else "reference"; tests patch in "interpret" (the kernel, emulated)."""
  return "pallas" if jax.default_backend() == "gpu" else "reference"


def _reference_batch(qe, bias, r, w, b, scale):
  return jax.vmap(lambda q, bi, x: reference(q, bi, x, w, b, scale))(qe, bias, r)


@functools.partial(jax.custom_vjp, nondiff_argnums=(5,))
def edge_mlp_softmax(qe, bias_NxKxH, r, w, b, scale: float = 1.0):
  """N queries: (a (N,K,H) float32, hbar: a tuple of (N,H,E)), the kernel on a GPU and
  `reference` (vmapped over queries) elsewhere: the same function. qe, r: tuples of (N,H,E)
  and (N,K_s,R) per key segment; w, b: tuples of (R,E) and (E,), shared by the queries."""
  impl = implementation()
  if impl == "reference":
    return _reference_batch(qe, bias_NxKxH, r, w, b, scale)
  return pallas(qe, bias_NxKxH, r, w, b, scale, interpret=impl == "interpret")


def _fwd(qe, bias, r, w, b, scale):
  return edge_mlp_softmax(qe, bias, r, w, b, scale), (qe, bias, r, w, b)


def _bwd(scale, res, g):
  return jax.vjp(lambda *x: _reference_batch(*x, scale), *res)[1](g)


edge_mlp_softmax.defvjp(_fwd, _bwd)
