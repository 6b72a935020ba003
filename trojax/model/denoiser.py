"""The Graph++ denoiser: graph attention with edge features over robot-link nodes (supplementary C).

One layer = a scene block (link queries attend to the P + E object and environment nodes through
OR / ER edge features) then a robot block (links attend to links through RR edge features), each a
pre-norm transformer block with an FFN, as T(R,O) alternates OR- and RR-attention (REFERENCE §2).
Edges enter attention as learned key and value offsets per edge (relative attention, Shaw et al.
2018): for query l and node k, logit = q_l . (k_k + W_ek e_lk) / sqrt(d) and the message is
v_k + W_ev e_lk. Time conditions every block by adaLN-zero (DiT, Peebles & Xie 2023): the
sinusoidal time embedding's MLP gives per-block shift, scale and gate, the gates start at zero.
Heads (Table 2's "output layer dims") map each link to its position noise (3) and rotation noise
(6). What does not depend on the noisy poses is split from the per-step work, so that DDIM does it
before its loop: `shared` (the scene nodes' keys and values for every layer, the links' geometry
embedding) once a call and shared across vmapped grasps, `conditioning` (the time MLP and every
adaLN modulation) for all the steps in one batch; `apply_shared` is the rest, and `apply` all
three (training, where each graph has its own timestep).

`edge_attention="factored"` evaluates the same function with the edge projections moved onto the
queries ((W_ek^T q) . e and (sum_k a_lk e_lk) W_ev): per edge it costs H*E multiply-adds instead of
2*E*D. "dense" forms the per-edge (G,K,H,d) offsets explicitly. "fused" is the factored order
with the logits, softmax and edge mean in one Pallas kernel on a GPU (kernels/edge_softmax.py:
one HBM pass over a block's edges instead of two; the jnp reference elsewhere). "folded" moves
the edge MLPs' last layer, which is linear, into the attention's edge projections (W2 W_ek,
W2 W_ev, per edge kind) and its bias into the keys and values: attention then runs on the MLP's
hidden layer, and the per-edge (E x E) matmul, the largest of the edges' work, is gone.
"fused_mlp" is the folded order with that hidden layer made on chip from the 10 raw edge
numbers, inside the attention kernel (kernels/edge_mlp_softmax.py), so no edge tensor passes
through HBM. All share parameters; tests check they agree.

Padded links are masked as attention keys and their outputs are zeroed, so they change no real
output. `footprint=False` drops F_pos and F_kin from the link input (the BPS-only ablation, D.2).
Single graph; vmap at the edge.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from kernels.edge_mlp_softmax import attend, edge_mlp_softmax
from kernels.edge_softmax import edge_softmax
from trojax.errors import TrojaxError
from trojax.model import graph, nn
from trojax.model.representation import REP_DIM

NUM_POS, NUM_KIN = 7, 8
EDGE_ATTENTION = ("factored", "dense", "fused", "folded", "fused_mlp")
FOLDED = ("folded", "fused_mlp")  # orders that fold the edge MLPs' last layer into the attention


@dataclasses.dataclass(frozen=True)
class DenoiserConfig:
  layers: int = 4  # Table 2 "Layers Num."; each layer is a scene block and a robot block
  heads: int = 4  # Table 2 "Attn. Heads Num."
  dim: int = 256  # Table 2 "Node Dim."
  edge_dim: int = 256  # Table 2 "Edge Dim."
  out_dims: tuple[int, ...] = (128, 64)  # Table 2 "Output Layer Dim.", per head (position, rotation)
  mlp_ratio: float = 3.5  # FFN width / dim (not published; fixed for every preset)
  link_embed_dim: int = 128  # link geometry embedding (REFERENCE §2)
  token_dim: int = 64  # VQ-VAE token width
  footprint: bool = True  # False: BPS-only link nodes (ablation of supplementary D.2)
  dtype: str = "bfloat16"  # matmul inputs/outputs; norms, softmax and outputs stay float32
  edge_attention: str = "factored"  # one of EDGE_ATTENTION: the same function, different cost
  scan_layers: bool = True  # False unrolls the layer loop (slower compiles; XLA's cost analysis
                            # counts a scan body once, an unrolled one per layer)

  def __post_init__(self):
    if self.dim % self.heads:
      raise TrojaxError(f"dim {self.dim} is not a multiple of heads {self.heads}")
    if self.edge_attention not in EDGE_ATTENTION:
      raise TrojaxError(f"edge_attention must be one of {EDGE_ATTENTION}, got {self.edge_attention!r}")

  @property
  def hidden(self) -> int:
    return int(round(self.mlp_ratio * self.dim))

  @property
  def compute_dtype(self):
    return jnp.dtype(self.dtype)


def _link_in_dim(cfg: DenoiserConfig) -> int:
  return REP_DIM + cfg.link_embed_dim + (NUM_POS + NUM_KIN if cfg.footprint else 0)


def _block_init(key, cfg: DenoiserConfig) -> dict:
  D, E = cfg.dim, cfg.edge_dim
  ks = jax.random.split(key, 7)
  return {"mod": nn.dense_init(ks[0], D, 6 * D, zero=True),
          "q": nn.dense_init(ks[1], D, D), "k": nn.dense_init(ks[2], D, D),
          "v": nn.dense_init(ks[3], D, D), "o": nn.dense_init(ks[4], D, D),
          "ek": nn.dense_init(ks[5], E, D, bias=False), "ev": nn.dense_init(ks[6], E, D, bias=False),
          "ffn": nn.mlp_init(jax.random.fold_in(key, 7), (D, cfg.hidden, D))}


def _layer_init(key, cfg: DenoiserConfig) -> dict:
  k1, k2 = jax.random.split(key)
  return {"scene": _block_init(k1, cfg), "rr": _block_init(k2, cfg)}


def init(key, cfg: DenoiserConfig) -> dict:
  D, E = cfg.dim, cfg.edge_dim
  ks = jax.random.split(key, 11)
  node_in = 3 + 1 + cfg.token_dim
  return {
      "time": nn.mlp_init(ks[0], (D, D, D)),
      "link_geom": nn.mlp_init(ks[1], (graph.LINK_GEOMETRY_DIM, cfg.link_embed_dim, cfg.link_embed_dim)),
      "link_in": nn.dense_init(ks[2], _link_in_dim(cfg), D),
      "obj_in": nn.dense_init(ks[3], node_in, D),
      "env_in": nn.dense_init(ks[4], node_in, D),
      "edge_rr": nn.mlp_init(ks[5], (graph.EDGE_DIM, E, E)),
      "edge_or": nn.mlp_init(ks[6], (graph.EDGE_DIM, E, E)),
      "edge_er": nn.mlp_init(ks[7], (graph.EDGE_DIM, E, E)),
      # Stacked along a leading layer axis and run with lax.scan: one compiled layer body.
      "layers": jax.vmap(lambda k: _layer_init(k, cfg))(jax.random.split(ks[8], cfg.layers)),
      "final_mod": nn.dense_init(ks[9], D, 2 * D, zero=True),
      "pos_head": nn.mlp_init(ks[10], (D,) + cfg.out_dims + (3,), zero_last=True),
      "rot_head": nn.mlp_init(jax.random.fold_in(ks[10], 1), (D,) + cfg.out_dims + (6,), zero_last=True),
  }


def time_embedding(t, dim: int):
  """Sinusoidal embedding of the (integer) timestep, (dim,) float32 (Vaswani et al. 2017)."""
  half = dim // 2
  freqs = jnp.exp(-math.log(10000.0) * jnp.arange(half, dtype=jnp.float32) / half)
  args = jnp.asarray(t, jnp.float32) * freqs
  return jnp.concatenate([jnp.cos(args), jnp.sin(args)])


def edge_attention(cfg: DenoiserConfig, q_GxHxd, k_KxHxd, v_KxHxd, e_GxKxE, wk_ExD, wv_ExD, mask_K):
  """Attention of G queries over K nodes with per-edge key/value offsets -> (G,H,d).

  `e_GxKxE` is one (G,K,E) array or a tuple of (G,K_s,E) key segments in key order (the scene
  block's object and environment edges): the factored and fused orders read each segment where
  it lies, so the edges are never copied into one tensor (a pass over them a DDIM step).
  """
  dt, H = cfg.compute_dtype, cfg.heads
  segs = e_GxKxE if isinstance(e_GxKxE, tuple) else (e_GxKxE,)
  if cfg.edge_attention in FOLDED:
    return _folded_attention(cfg, q_GxHxd, k_KxHxd, v_KxHxd, segs, wk_ExD, wv_ExD, mask_K)
  E, d = segs[0].shape[-1], q_GxHxd.shape[-1]
  wk_ExHxd, wv_ExHxd = (w.astype(dt).reshape(E, H, d) for w in (wk_ExD, wv_ExD))
  f32 = jnp.float32
  if cfg.edge_attention == "fused":
    return _fused_attention(q_GxHxd, k_KxHxd, v_KxHxd, segs, wk_ExHxd, wv_ExHxd, mask_K)
  if cfg.edge_attention == "dense":  # the slow order, kept for checking: one tensor is simplest
    e_GxKxE = jnp.concatenate(segs, axis=1) if len(segs) > 1 else segs[0]
    ek_GxKxHxd = jnp.einsum("lke,ehd->lkhd", e_GxKxE, wk_ExHxd)
    logits_GxKxH = jnp.einsum("lhd,lkhd->lkh", q_GxHxd, k_KxHxd[None] + ek_GxKxHxd,
                              preferred_element_type=f32)
  else:
    qe_GxHxE = jnp.einsum("lhd,ehd->lhe", q_GxHxd, wk_ExHxd)
    edge_GxKxH = jnp.concatenate([jnp.einsum("lhe,lke->lkh", qe_GxHxE, x, preferred_element_type=f32)
                                  for x in segs], axis=1)  # H wide: cheap to join
    logits_GxKxH = jnp.einsum("lhd,khd->lkh", q_GxHxd, k_KxHxd, preferred_element_type=f32) + edge_GxKxH
  logits_GxKxH = jnp.where(mask_K[None, :, None], logits_GxKxH / math.sqrt(d), -1e30)
  a_GxKxH = jax.nn.softmax(logits_GxKxH, axis=1).astype(dt)
  if cfg.edge_attention == "dense":
    ev_GxKxHxd = jnp.einsum("lke,ehd->lkhd", e_GxKxE, wv_ExHxd)
    return jnp.einsum("lkh,lkhd->lhd", a_GxKxH, v_KxHxd[None] + ev_GxKxHxd)
  starts = [0, *itertools.accumulate(x.shape[1] for x in segs)]
  # summed in float32 and rounded once, as one contraction over all keys would be
  ebar_GxHxE = sum(jnp.einsum("lkh,lke->lhe", a_GxKxH[:, lo:hi], x, preferred_element_type=f32)
                   for lo, hi, x in zip(starts, starts[1:], segs)).astype(dt)
  return (jnp.einsum("lkh,khd->lhd", a_GxKxH, v_KxHxd) +
          jnp.einsum("lhe,ehd->lhd", ebar_GxHxE, wv_ExHxd))


def _fused_attention(q_GxHxd, k_KxHxd, v_KxHxd, segs, wk_ExHxd, wv_ExHxd, mask_K):
  """The factored order with kernels.edge_softmax over the query links (weights and edge mean),
  the edges' key segments passed to the kernel as they are."""
  dt, d = segs[0].dtype, q_GxHxd.shape[-1]
  qe_GxHxE = jnp.einsum("lhd,ehd->lhe", q_GxHxd, wk_ExHxd)
  node_GxKxH = jnp.einsum("lhd,khd->lkh", q_GxHxd, k_KxHxd, preferred_element_type=jnp.float32)
  bias_GxKxH = jnp.where(mask_K[None, :, None], node_GxKxH / math.sqrt(d), -1e30)
  a_GxKxH, ebar_GxHxE = edge_softmax(qe_GxHxE, bias_GxKxH, segs, 1.0 / math.sqrt(d))
  return (jnp.einsum("lkh,khd->lhd", a_GxKxH.astype(dt), v_KxHxd) +
          jnp.einsum("lhe,ehd->lhd", ebar_GxHxE, wv_ExHxd))


class RawEdges(NamedTuple):
  """One edge kind as "fused_mlp" passes it to its kernel: the raw (G,K,10) edge vectors and
  the edge MLP's first layer, w (10,E) and b (E,), from which the kernel makes the hidden layer."""

  r: jax.Array
  w: jax.Array
  b: jax.Array


def _folded_attention(cfg, q_GxHxd, k_KxHxd, v_KxHxd, segs, wk_SxExD, wv_SxExD, mask_K):
  """The factored order over the edge MLPs' hidden layer (FOLDED; `fold_layers`): each key
  segment s has its own folded weights wk[s], wv[s] (its edge kind's W2 W_ek, W2 W_ev), so the
  query moves onto each kind's hidden channels and each kind's mean edge is projected apart.
  Segments are hidden-layer arrays ("folded") or RawEdges ("fused_mlp")."""
  dt, H, d = cfg.compute_dtype, cfg.heads, q_GxHxd.shape[-1]
  f32 = jnp.float32
  per_seg = lambda w: w.astype(dt).reshape(len(segs), w.shape[-2], H, d)
  wk_SxExHxd, wv_SxExHxd = per_seg(wk_SxExD), per_seg(wv_SxExD)
  qe = tuple(jnp.einsum("lhd,ehd->lhe", q_GxHxd, w) for w in wk_SxExHxd)
  node_GxKxH = jnp.einsum("lhd,khd->lkh", q_GxHxd, k_KxHxd, preferred_element_type=f32)
  bias_GxKxH = jnp.where(mask_K[None, :, None], node_GxKxH / math.sqrt(d), -1e30)
  if cfg.edge_attention == "fused_mlp":
    a_GxKxH, hbar = edge_mlp_softmax(qe, bias_GxKxH, tuple(x.r for x in segs),
                                     tuple(x.w for x in segs), tuple(x.b for x in segs), 1.0 / math.sqrt(d))
  else:  # the kernel's own function, on the hidden layer XLA made (masked keys: -1e30 already)
    a_GxKxH, hbar = jax.vmap(lambda q, bias, h: attend(q, bias, h, 1.0 / math.sqrt(d)))(qe, bias_GxKxH, segs)
  out = jnp.einsum("lkh,khd->lhd", a_GxKxH.astype(dt), v_KxHxd, preferred_element_type=f32)
  for hbar_s, w in zip(hbar, wv_SxExHxd):  # summed in float32, rounded once
    out = out + jnp.einsum("lhe,ehd->lhd", hbar_s, w, preferred_element_type=f32)
  return out.astype(dt)


def fold_layers(p: dict) -> dict:
  """p["layers"] for the FOLDED orders. An edge kind's MLP ends in a linear layer, e = h W2 + b2,
  so e W_ek = h (W2 W_ek) + b2 W_ek: each block's edge weights become W2 W_ek and W2 W_ev, stacked
  (S,E,D) over the edge kinds it reads (scene: object, environment; robot: links), and b2 W_ek,
  b2 W_ev shift that kind's keys and values. The robot block's shift is the same for every key,
  so it joins the k and v biases; the scene block's is per kind ("shift", (S,D) each), which
  `shared` adds to the scene keys and values. Float32, as the parameters are; `shared` calls it
  once a call (sampling) or a step (training)."""
  hi = jax.lax.Precision.HIGHEST

  def block(bp: dict, kinds: tuple) -> dict:
    w2_SxExE = jnp.stack([p[k][-1]["w"] for k in kinds])
    b2_SxE = jnp.stack([p[k][-1]["b"] for k in kinds])
    out = dict(bp, **{n: {"w": jnp.einsum("sie,ed->sid", w2_SxExE, bp[n]["w"], precision=hi)}
                      for n in ("ek", "ev")})
    shift = {kv: jnp.einsum("se,ed->sd", b2_SxE, bp[n]["w"], precision=hi) for kv, n in (("k", "ek"), ("v", "ev"))}
    if len(kinds) == 1:
      return dict(out, **{kv: {"w": bp[kv]["w"], "b": bp[kv]["b"] + shift[kv][0]} for kv in shift})
    return dict(out, shift=shift)

  return jax.vmap(lambda lp: {"scene": block(lp["scene"], ("edge_or", "edge_er")),
                              "rr": block(lp["rr"], ("edge_rr",))})(p["layers"])


def _modulate(h_GxD, shift_D, scale_D):
  return nn.layer_norm(h_GxD) * (1.0 + scale_D[None]) + shift_D[None]


def block(p: dict, cfg: DenoiserConfig, h_GxD, mod_6xD, kv, e_GxKxE, mask_K):
  """Pre-norm attention + FFN block with adaLN-zero (`mod_6xD`: shift, scale, gate twice).

  `kv` is the scene block's precomputed (K,H,d) keys and values, or None for self-attention.
  """
  dt, H = cfg.compute_dtype, cfg.heads
  G, D = h_GxD.shape
  sh1, sc1, g1, sh2, sc2, g2 = mod_6xD
  hn_GxD = _modulate(h_GxD, sh1, sc1)
  q = nn.dense(p["q"], hn_GxD, dt).reshape(G, H, D // H)
  if kv is None:
    kv = (nn.dense(p["k"], hn_GxD, dt).reshape(G, H, D // H),
          nn.dense(p["v"], hn_GxD, dt).reshape(G, H, D // H))
  att_GxHxd = edge_attention(cfg, q, *kv, e_GxKxE, p["ek"]["w"], p["ev"]["w"], mask_K)
  h_GxD = h_GxD + g1[None] * nn.dense(p["o"], att_GxHxd.reshape(G, D), dt).astype(jnp.float32)
  ff_GxD = nn.mlp(p["ffn"], _modulate(h_GxD, sh2, sc2), dt)
  return h_GxD + g2[None] * ff_GxD.astype(jnp.float32)


def link_tokens(p: dict, cfg: DenoiserConfig, x_Gx9, geo_GxC, links: graph.LinkInputs):
  """(G,D) float32 from the noisy link vectors and the links' embedded geometry (`Shared.geo`)."""
  parts = [x_Gx9.astype(jnp.float32), geo_GxC]
  if cfg.footprint:
    parts += [links.pos, links.kin]
  return nn.dense(p["link_in"], jnp.concatenate(parts, axis=-1), cfg.compute_dtype).astype(jnp.float32)


def scene_tokens(p: dict, cfg: DenoiserConfig, scene: graph.SceneNodes):
  """(P+E, D) float32, layer-normed: the keys' and values' source in every scene block."""
  dt = cfg.compute_dtype
  node = lambda c, s, tok: jnp.concatenate([c, s[:, None], tok], axis=-1).astype(jnp.float32)
  obj = nn.dense(p["obj_in"], node(scene.obj_centre, scene.obj_scale, scene.obj_token), dt)
  env = nn.dense(p["env_in"], node(scene.env_centre, scene.env_scale, scene.env_token), dt)
  return nn.layer_norm(jnp.concatenate([obj, env], axis=0))


def edge_features(p: dict, cfg: DenoiserConfig, x_Gx9, scene: graph.SceneNodes):
  """RR (G,G,E) and scene edge features in the compute dtype; the scene's as the key segments
  ((G,P,E) object, (G,E_env,E) environment) that edge_attention takes, in the scene tokens'
  order. The FOLDED orders take each kind as a one-segment tuple of the MLP's hidden layer
  ("folded") or of its RawEdges ("fused_mlp"), since their edge weights are per kind."""
  dt = cfg.compute_dtype
  kinds = tuple(zip(("edge_rr", "edge_or", "edge_er"), graph.edges(x_Gx9, scene)))
  if cfg.edge_attention == "fused_mlp":
    if any(len(p[k]) != 2 for k, _ in kinds):
      raise TrojaxError("edge_attention 'fused_mlp' needs two-layer edge MLPs")
    rr, orr, er = (RawEdges(r, p[k][0]["w"], p[k][0]["b"]) for k, r in kinds)
    return (rr,), (orr, er)
  if cfg.edge_attention in FOLDED:
    rr, orr, er = (nn.mlp(p[k][:-1], r, dt, final_activation=True) for k, r in kinds)
    return (rr,), (orr, er)
  rr, orr, er = (nn.mlp(p[k], r, dt) for k, r in kinds)
  return rr, (orr, er)


class Shared(NamedTuple):
  """What a graph's denoising steps share: nothing in it depends on the noisy poses or the step.

  `scene_kv`: each layer's scene-block keys and values, ((layers,K,H,d), (layers,K,H,d)) in the
  compute dtype; `geo`: the links' embedded geometry (G, link_embed_dim) float32; `layers`: the
  layer weights in the form the evaluation order reads (`fold_layers` for the FOLDED orders).
  """

  scene_kv: tuple
  geo: jax.Array
  links: graph.LinkInputs
  scene: graph.SceneNodes
  layers: dict


def shared(p: dict, cfg: DenoiserConfig, links: graph.LinkInputs, scene: graph.SceneNodes,
           scale) -> Shared:
  """The step-invariant part of `apply`; `scale` is the object's scale s in metres
  (`representation.Frame.scale`). DDIM computes it once a call, not once a step."""
  dt, H = cfg.compute_dtype, cfg.heads
  s_KxD = scene_tokens(p, cfg, scene)
  (K, D), P = s_KxD.shape, scene.obj_centre.shape[0]
  layers = fold_layers(p) if cfg.edge_attention in FOLDED else p["layers"]

  def heads(bp: dict, name: str):
    y_KxD = nn.dense(bp[name], s_KxD, dt)
    if "shift" in bp:  # the folded edge bias of each kind: object rows, then environment rows
      s_2xD = bp["shift"][name]
      y_KxD = y_KxD + jnp.concatenate([jnp.broadcast_to(s_2xD[0], (P, D)),
                                       jnp.broadcast_to(s_2xD[1], (K - P, D))]).astype(dt)
    return y_KxD.reshape(K, H, D // H)

  kv = jax.vmap(lambda lp: (heads(lp["scene"], "k"), heads(lp["scene"], "v")))(layers)
  geo = nn.mlp(p["link_geom"], graph.link_geometry(links, scale), dt, final_activation=True)
  return Shared(kv, geo.astype(jnp.float32), links, scene, layers)


def conditioning(p: dict, cfg: DenoiserConfig, t) -> dict:
  """Every adaLN modulation at timestep t: "blocks" (layers, 2, 6, D) for each layer's scene and
  robot blocks and "final" (2, D), float32. A function of t alone, so DDIM computes it for all its
  steps in one batch before the loop (the mod weights are 31% of 0.2B's parameters)."""
  D = cfg.dim
  c_D = jax.nn.silu(nn.mlp(p["time"], time_embedding(t, D)))
  mods = jax.vmap(lambda lp: jnp.stack([nn.dense(lp[b]["mod"], c_D) for b in ("scene", "rr")]))
  return {"blocks": mods(p["layers"]).reshape(cfg.layers, 2, 6, D),
          "final": nn.dense(p["final_mod"], c_D).reshape(2, D)}


def apply_shared(p: dict, cfg: DenoiserConfig, x_Gx9, cond: dict, sh: Shared):
  """`apply` from its step-invariant parts: `cond` from `conditioning`, `sh` from `shared`."""
  h_GxD = link_tokens(p, cfg, x_Gx9, sh.geo, sh.links)
  e_rr, e_scene = edge_features(p, cfg, x_Gx9, sh.scene)
  all_K = jnp.ones((sh.scene_kv[0].shape[1],), bool)

  def layer(h, inp):
    lp, k, v, mod = inp
    h = block(lp["scene"], cfg, h, mod[0], (k, v), e_scene, all_K)
    return block(lp["rr"], cfg, h, mod[1], None, e_rr, sh.links.mask), None

  xs = (sh.layers, *sh.scene_kv, cond["blocks"])
  h_GxD, _ = jax.lax.scan(layer, h_GxD, xs, unroll=not cfg.scan_layers)
  hn_GxD = _modulate(h_GxD, *cond["final"])
  eps = jnp.concatenate([nn.mlp(p["pos_head"], hn_GxD, cfg.compute_dtype),
                         nn.mlp(p["rot_head"], hn_GxD, cfg.compute_dtype)], axis=-1)
  return eps.astype(jnp.float32) * sh.links.mask[:, None]


def apply(p: dict, cfg: DenoiserConfig, x_Gx9, t, links: graph.LinkInputs,
          scene: graph.SceneNodes, scale):
  """Noisy link vectors (G,9) at timestep t -> predicted noise (G,9) float32 (0 on padding).

  `scale` is the object's scale s in metres (`representation.Frame.scale`).
  """
  return apply_shared(p, cfg, x_Gx9, conditioning(p, cfg, t), shared(p, cfg, links, scene, scale))


def flops(cfg: DenoiserConfig, *, links: int = 25, scene_nodes: int = 50,
          graphs_per_scene: int = 1, graphs_per_timestep: int = 1) -> float:
  """Multiply-add FLOPs (2 per MAC) of one graph forward, counted from the shapes above.

  The scene's and hand's own work (the scene nodes' projection, each scene block's key / value
  projections, the link geometry MLP) and the timestep's (time MLP, adaLN modulations) do not
  depend on the noisy poses: a vmap over graphs that share them does that work once (vmap
  batches only what depends on the batched input). A DDIM step shares both among a scene's
  grasps; training shares the scene among its N_t noised copies. This is the model-FLOPs count
  for utilisation: on the GPU, XLA's cost analysis counts a cuBLAS matmul as a few FLOPs
  (jax-ml/jax#22249); on the CPU it agrees with this count (tests).
  """
  D, E, H, F, G, K = cfg.dim, cfg.edge_dim, cfg.heads, cfg.hidden, links, scene_nodes
  mm = lambda m, *dims: 2 * m * sum(a * b for a, b in zip(dims[:-1], dims[1:]))
  scene = (mm(K, 3 + 1 + cfg.token_dim, D) + cfg.layers * 2 * mm(K, D, D) +
           mm(G, graph.LINK_GEOMETRY_DIM, cfg.link_embed_dim, cfg.link_embed_dim))
  time = mm(1, D, D, D) + cfg.layers * 2 * mm(1, D, 6 * D) + mm(1, D, 2 * D)
  folded = cfg.edge_attention in FOLDED  # the edge MLPs' last layer is in the weights instead
  edge_mlp = (graph.EDGE_DIM, E) if folded else (graph.EDGE_DIM, E, E)
  total = mm(G, _link_in_dim(cfg), D) + mm(G * G + G * K, *edge_mlp)

  def attention(keys, kinds, project_keys=True):
    node = mm(G, D, D) * 2 + (mm(keys, D, D) * 2 if project_keys else 0) + mm(G, D, F, D)
    if cfg.edge_attention == "dense":
      edge = 2 * mm(G * keys, E, D) + 2 * 2 * G * keys * D
    else:  # the query onto the edge channels and the mean edge back, once per edge kind if folded
      edge = 2 * (kinds if folded else 1) * mm(G, E, D) + 2 * 2 * G * keys * D + 2 * 2 * G * keys * H * E
    return node + edge

  total += cfg.layers * (attention(K, 2, project_keys=False) + attention(G, 1))
  total += mm(G, D, *cfg.out_dims, 3) + mm(G, D, *cfg.out_dims, 6)
  return total + scene / graphs_per_scene + time / graphs_per_timestep


def fold_flops(cfg: DenoiserConfig) -> float:
  """FLOPs of `fold_layers` (the FOLDED orders' weight products), 0 for the others. Once a
  sampling call, not once a graph forward, so `flops` leaves it out: a forward's count stays
  what every forward must do."""
  if cfg.edge_attention not in FOLDED:
    return 0.0
  E, D = cfg.edge_dim, cfg.dim
  return cfg.layers * 3 * 2 * (2 * E * E * D + 2 * E * D)  # 3 edge kinds x (W_ek, W_ev)
