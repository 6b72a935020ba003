"""`trojax.sample`: grasps for a scene and any hand, diffusion then retargeting (supplementary C).

  grasps = trojax.sample(params, scene, hand, num_grasps=16, key=jax.random.key(0))

`params` comes from `trojax.model.init` or `trojax.load_checkpoint`; `scene` is anything with
`object_points` (N_o,3) and `env_points` (N_e,3) in world metres (a `trojax.Scene`); `hand` a
`HandModel`, a library name or a URDF/MJCF path. One program per (model config, hand, num_grasps,
conditioned or not) is compiled and cached: scene encoding (patches + VQ-VAE), DDIM over the
graph links vmapped over grasps, and multi-seed IK (`trojax.ik.retarget_batch`) on the denoised
link poses. `condition` (a (3,3) / (4,4) palm orientation in the world, or one per grasp)
switches to orientation-conditioned sampling (REFERENCE.md §3): the palm's +z is the approach
direction (docs/HANDS.md).

`edge_attention` picks the denoiser's evaluation order for the call (the same function on the same
parameters, trojax/model/denoiser.py): None runs GPU_ORDER on a GPU for a model stored as
"factored" or "folded": "fused" (kernels/edge_softmax.py) sampled 10M 1.14x faster than "factored"
(H100 and H200) and 0.2B 1.01-1.12x (two H200s), never slower (docs/BENCHMARKS.md, 2026-12-23);
"fused_mlp" was slower than "fused" on an H200, 0.87x for 10M and 0.46x for 0.2B (2026-12-24).
Elsewhere it runs "folded" (the edge MLPs' last layer folded into the attention weights): on the
CPU here one scene x 16 grasps' diffusion took 162 ms against 190 factored for the tiny model,
1.41 s against 1.66 s for 10M (experiments/bench_orders.py, interleaved medians, 2026-12-24). Training keeps the model's order.
`unroll` does the same for the denoiser's layer loop: None unrolls it on a GPU (whatever the
model's `scan_layers`), where one scene x 16 grasps ran 1.05x (0.2B) and 1.10x (10M) faster on an
H200 (2026-12-24): a scanned loop slices and casts each layer's weights in every DDIM step.
Elsewhere the model's own `scan_layers` stands (on the CPU unrolling made 10M slower).

Note: `trojax.sample` is this function (re-exported); the module is `trojax.sample` too, so
import helpers with `from trojax.sample import Grasps, denoise`.
"""

from __future__ import annotations

import collections
import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from trojax import ik, se3
from trojax.errors import TrojaxError
from trojax.hand.model import FIXED, HandModel, forward_kinematics, jit_forward_kinematics
from trojax.model import diffusion, graph, representation
from trojax.model.denoiser import EDGE_ATTENTION
from trojax.model.params import Params


@dataclasses.dataclass(frozen=True)
class Grasps:
  """G grasps of one hand (L links, J joints)."""

  T_world_root: jax.Array  # (G,4,4) wrist pose
  q: jax.Array  # (G,J) actuated joints, in hand.joint_names order
  T_world_link: jax.Array  # (G,L,4,4) denoised targets on graph links; FK of the grasp elsewhere
  ik_error: jax.Array  # (G,) mean distance (m) of the retargeted graph links to their targets
  target_mask: jax.Array  # (L,) True on links whose T_world_link is a denoised target


jax.tree_util.register_dataclass(Grasps, data_fields=[f.name for f in dataclasses.fields(Grasps)],
                                 meta_fields=[])


def _hand(hand) -> HandModel:
  if isinstance(hand, HandModel):
    if hand.features is None:
      raise TrojaxError(f"hand {hand.name!r} has no graph features: load it with trojax.load_hand")
    return hand
  if isinstance(hand, (str, Path)):
    from trojax.hand.library import load_hand
    return load_hand(hand)
  raise TrojaxError(f"hand must be a HandModel, a library name or a URDF/MJCF path, got {type(hand).__name__}")


def _points(scene, name: str, k: int, num: int) -> np.ndarray:
  if not hasattr(scene, name):
    raise TrojaxError(f"scene has no {name!r}: pass a trojax.Scene (or any object with "
                      f"object_points and env_points)")
  pts = np.asarray(getattr(scene, name), dtype=np.float32)
  if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < max(k, num):
    raise TrojaxError(f"scene.{name} must have shape (N, 3) with N >= {max(k, num)}, got {pts.shape}")
  if not np.all(np.isfinite(pts)):
    raise TrojaxError(f"scene.{name} contains NaN or infinite values")
  return pts


def _condition(condition, num_grasps: int) -> np.ndarray:
  """None or (3,3)/(4,4)/(G,3,3)/(G,4,4) -> (G,3,3) float32 rotations, checked."""
  R = np.asarray(condition, dtype=np.float64)
  if R.shape[-2:] == (4, 4):
    R = R[..., :3, :3]
  if R.shape == (3, 3):
    R = np.broadcast_to(R, (num_grasps, 3, 3))
  if R.shape != (num_grasps, 3, 3):
    raise TrojaxError(f"condition must be a (3,3) or (4,4) palm orientation, or one per grasp "
                      f"({num_grasps},3,3), got {np.shape(condition)}")
  err = np.abs(np.einsum("gji,gjk->gik", R, R) - np.eye(3)[None]).max()
  if not np.isfinite(err) or err > 1e-3 or np.any(np.linalg.det(R) < 0):
    raise TrojaxError("condition is not a rotation (R^T R != I or det < 0)")
  return R.astype(np.float32)


@dataclasses.dataclass(frozen=True)
class _HandArrays:
  """Host-side constants of one hand for the program (numpy, closed over)."""

  graph_index: np.ndarray  # (n,) positions in the padded graph of the real links
  link_index: np.ndarray  # (n,) their indices in hand.link_names
  target_mask: np.ndarray  # (L,) bool
  T_palm_link: np.ndarray  # (G,4,4) graph links in the rest pose, palm frame (identity on padding)
  palm_weight: np.ndarray  # (G,) weight of each link in the palm-rotation estimate


def _hand_arrays(hand: HandModel) -> _HandArrays:
  f = hand.features
  graph_index = np.flatnonzero(f.mask)
  link_index = np.asarray(f.link_index)[graph_index]
  target_mask = np.zeros(hand.num_links, bool)
  target_mask[link_index] = True
  T_root_link = np.asarray(jit_forward_kinematics(hand, np.eye(4), hand.rest.astype(np.float64)), np.float64)
  T_palm_link = np.tile(np.eye(4), (f.mask.shape[0], 1, 1))
  T_palm_link[graph_index] = np.linalg.inv(hand.T_root_palm)[None] @ T_root_link[link_index]
  depth = np.zeros(hand.num_links, int)
  for i in range(1, hand.num_links):
    depth[i] = depth[hand.parent[i]] + (hand.kind[i] != FIXED)
  # As in IK's rigid fit: the palm and finger bases fix the palm; the rest barely counts.
  w = np.zeros(f.mask.shape[0])
  w[graph_index] = np.where(depth[link_index] <= 1, 1.0, 0.05)
  return _HandArrays(graph_index, link_index, target_mask, T_palm_link, w)


def _initial_links(arr: _HandArrays, R_target_3x3, scale):
  """The rest hand with its palm at R_target, palm centre one object radius from the centre
  against the approach direction (+z of the palm), as object-normalised link vectors (G,9)."""
  T_palm = jnp.asarray(arr.T_palm_link, jnp.float32)
  p_world_palm = -R_target_3x3[:, 2]  # in object radii
  R = jnp.einsum("ij,ljk->lik", R_target_3x3, T_palm[:, :3, :3])
  t = p_world_palm[None] + jnp.einsum("ij,lj->li", R_target_3x3, T_palm[:, :3, 3]) / scale
  return jnp.concatenate([t, se3.matrix_to_6d(R)], axis=-1)


def _denoise_program(params: Params, hand: HandModel, arr: _HandArrays, num_grasps: int,
                     conditioned: bool):
  cfg = params.config
  links = graph.link_inputs(hand.features)
  R_link_palm = jnp.asarray(np.swapaxes(arr.T_palm_link[:, :3, :3], -1, -2), jnp.float32)
  w_palm = jnp.asarray(arr.palm_weight, jnp.float32)

  def run(p: Params, object_points, env_points, R_target_Gx3x3, key):
    scene, frame = graph.encode_scene(p.vqvae, cfg.patches, object_points, env_points)
    keys = jax.random.split(jax.random.split(key)[0], num_grasps)  # [1] is IK's (see below)
    if conditioned:
      def one(k, R):
        x_init = _initial_links(arr, R, frame.scale)
        return diffusion.conditioned_links(p.denoiser, cfg, links, scene, frame.scale, x_init, R,
                                           R_link_palm, w_palm, key=k)
      x0 = jax.vmap(one)(keys, R_target_Gx3x3)
    else:
      x0 = jax.vmap(lambda k: diffusion.sample_links(p.denoiser, cfg, links, scene, frame.scale,
                                                     key=k))(keys)
    T_graph = representation.decode(x0, frame)  # (G,25,4,4)
    T = jnp.broadcast_to(jnp.eye(4, dtype=jnp.float32), (num_grasps, hand.num_links, 4, 4))
    return T.at[:, arr.link_index].set(T_graph[:, arr.graph_index])

  return run


def _sample_program(params: Params, hand: HandModel, arr: _HandArrays, num_grasps: int,
                    conditioned: bool, num_seeds: int):
  denoise_fn = _denoise_program(params, hand, arr, num_grasps, conditioned)
  mask = jnp.asarray(arr.target_mask)

  def run(p: Params, object_points, env_points, R_target_Gx3x3, key):
    targets = denoise_fn(p, object_points, env_points, R_target_Gx3x3, key)
    k_ik = jax.random.split(key)[1]
    res = ik.retarget_batch(hand, targets, mask, key=k_ik, num_seeds=num_seeds)
    fk = jax.vmap(forward_kinematics, in_axes=(None, 0, 0))(hand, res.T_world_root, res.q)
    T_world_link = jnp.where(mask[None, :, None, None], targets, fk)
    return Grasps(res.T_world_root, res.q, T_world_link, res.position_error, mask)

  return run


# One compiled program per (config, hand, num_grasps, conditioned, IK or not, seeds). Hands are
# not hashable (numpy fields), so they are keyed by identity and kept alive in the entry.
_PROGRAMS: collections.OrderedDict = collections.OrderedDict()
_MAX_PROGRAMS = 32


def _program(params: Params, hand: HandModel, num_grasps: int, conditioned: bool, retarget: bool,
             num_seeds: int):
  """-> (jitted program, the hand's host arrays), built once per key."""
  key = (params.config, id(hand), num_grasps, conditioned, retarget, num_seeds)
  entry = _PROGRAMS.get(key)
  if entry is None or entry[0] is not hand:
    arr = _hand_arrays(hand)
    build = _sample_program(params, hand, arr, num_grasps, conditioned, num_seeds) if retarget \
        else _denoise_program(params, hand, arr, num_grasps, conditioned)
    entry = (hand, jax.jit(build), arr)
    _PROGRAMS[key] = entry
    while len(_PROGRAMS) > _MAX_PROGRAMS:
      _PROGRAMS.popitem(last=False)
  _PROGRAMS.move_to_end(key)
  return entry[1], entry[2]


def _on_gpu() -> bool:
  return jax.default_backend() == "gpu"


GPU_ORDER = "fused"  # a factored or folded model's default order on a GPU (module docstring)


def _evaluated_as(params: Params, edge_attention: str | None, unroll: bool | None) -> Params:
  """params whose denoiser runs in `edge_attention` order, its layer loop unrolled or scanned as
  `unroll` says (None: the module docstring's defaults)."""
  own, gpu = params.config.denoiser, _on_gpu()
  if edge_attention is None:
    edge_attention = own.edge_attention
    if own.edge_attention in ("factored", "folded"):  # what training stores; the same function
      edge_attention = GPU_ORDER if gpu else "folded"
  if edge_attention not in EDGE_ATTENTION:
    raise TrojaxError(f"edge_attention must be None or one of {EDGE_ATTENTION}, got {edge_attention!r}")
  if unroll is not None and not isinstance(unroll, bool):
    raise TrojaxError(f"unroll must be None, True or False, got {unroll!r}")
  scan = (own.scan_layers and not gpu) if unroll is None else not unroll
  if (edge_attention, scan) == (own.edge_attention, own.scan_layers):
    return params
  d = dataclasses.replace(own, edge_attention=edge_attention, scan_layers=scan)
  return dataclasses.replace(params, config=dataclasses.replace(params.config, denoiser=d))


def _prepare(params, scene, hand, num_grasps, condition, edge_attention, unroll):
  if not isinstance(params, Params):
    raise TrojaxError(f"params must be a trojax.model.Params (from trojax.model.init or "
                      f"trojax.load_checkpoint), got {type(params).__name__}")
  params = _evaluated_as(params, edge_attention, unroll)
  if not isinstance(num_grasps, (int, np.integer)) or num_grasps < 1:
    raise TrojaxError(f"num_grasps must be a positive int, got {num_grasps!r}")
  hand = _hand(hand)
  pc = params.config.patches
  obj = _points(scene, "object_points", pc.object_k, pc.num_object)
  env = _points(scene, "env_points", pc.env_k, pc.num_env)
  R = np.broadcast_to(np.eye(3, dtype=np.float32), (num_grasps, 3, 3)) if condition is None \
      else _condition(condition, num_grasps)
  return params, hand, obj, env, R


def sample(params: Params, scene, hand, *, num_grasps: int, key, condition=None,
           num_seeds: int = 8, edge_attention: str | None = None, unroll: bool | None = None) -> Grasps:
  """Samples `num_grasps` grasps of `hand` for `scene`: DDIM over link poses, then IK."""
  params, hand, obj, env, R = _prepare(params, scene, hand, num_grasps, condition, edge_attention, unroll)
  run, _ = _program(params, hand, int(num_grasps), condition is not None, True, int(num_seeds))
  return run(params, obj, env, R, key)


def denoise(params: Params, scene, hand, *, num_grasps: int, key, condition=None,
            edge_attention: str | None = None, unroll: bool | None = None):
  """Diffusion only: (G,L,4,4) denoised link poses (identity on links outside the graph) and
  the (L,) mask of graph links. What `sample` retargets; for timing and inspection."""
  params, hand, obj, env, R = _prepare(params, scene, hand, num_grasps, condition, edge_attention, unroll)
  run, arr = _program(params, hand, int(num_grasps), condition is not None, False, 0)
  return run(params, obj, env, R, key), jnp.asarray(arr.target_mask)
