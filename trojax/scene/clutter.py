"""Stage 3 of the grasp data: cluttered scenes (table, shelf, box) around tabletop grasps.

`build_scenes(hand, object_id, T_world_object, T_world_root, q)` takes B stage-2 rows of one
target (its resting pose and the grasp in it) and returns, per row, a `ClutterScene` (or None
when the grasp fits no placement in the environment): one environment template and one set of
obstacle ids per call, a placement, a forbidden region and settled obstacles per row. All rows
of a call settle together in one MJX model (trojax.sim.settle), vmapped over the rows.

Templates (`sample_env`; world z up, the support at z = 0, the environment centred on the origin;
trojax.scene.scene.EnvSpec gives the parts):
  table  square, side U(0.70, 1.00) m: EnvSpec("table", (side, side)).
  shelf  length U(0.80, 1.30) along y, depth U(0.20, 0.40) along x, height U(0.35, 0.50), boards
         SHELF_THICKNESS = 2 cm; open toward -x: EnvSpec("shelf", (depth, length, height, t)).
  box    square, inner side U(0.70, 1.00), walls U(0.25, 0.35) m high, BOX_THICKNESS = 1 cm:
         EnvSpec("box", (side, side, wall, t)).
The footprint where things may stand (`interior`) is the table's square, the box's inner square,
and the shelf's floor (x in [-depth/2, depth/2], |y| <= length/2, under the top board); the
floor is MuJoCo's infinite plane in all three, so anything that leaves the footprint is caught by
the footprint test, not by falling.

Per row:
1. Placement: the row's object and hand turned about the vertical through the object's origin
   and translated so that the object's footprint lies inside the interior, `target_margin` = 2 cm
   from its edges (and under the shelf's top board). Yaw uniform, except in the shelf, where the
   arm proxy's horizontal direction is turned toward the open side (-x), +-`shelf_jitter` = 30
   degrees, unless the arm is within 60 degrees of vertical. Up to `placement_tries` = 16
   placements; the first whose hand and arm penetrate no part of the environment (walls, boards,
   floor) by more than `tolerance` = 1 mm (trojax.sim.penetration, exact, as stage 2) is kept;
   none: the row gets None.
2. Forbidden region: the 2-D convex hull, on the support plane, of the target's hull vertices and
   the hand's collision-shape vertices (trojax.sim.penetration.surface_points) at the grasp and,
   because the check starts from the opened hand (25% toward the opening limits,
   trojax.sim.closing.protocol_targets), at that open pose too, plus the arm proxy capsule
   (`include_arm`): the check fails grasps whose arm penetrates an obstacle, so the arm's
   corridor is kept clear as well (the paper projects hand and object only; it has no arm).
3. Obstacles: K ~ U{15..25} ids drawn (with replacement) from `pool` (default
   trojax.data.objects.object_set("primitives")), the same ids for every row of the call (one
   model); each released at rest, with a uniform random orientation, its bounding sphere (of its
   settle box) `drop_gap` = 1 cm clear of the floor, of the other obstacles and of the region
   (dilated by `margin` = 5 mm, and enlarged by the target's settle box). Where: around the
   target, its centre + N(0, s^2) per axis (kept inside the interior), with one spread s ~
   U(`spread`) = U(8, 30 cm) per row, so that scenes range from a tight ring of clutter to
   obstacles scattered over the whole support (uniform over a 1 m table would leave most
   targets with nothing near them, and the difficulty scores with little range). Those that do
   not fit at floor level go up in 10 cm layers (in the shelf, only under its top board) and
   fall onto the others; any that fits nowhere (100 candidates a layer) is left out of that row
   (parked far away, trojax.sim.settle).
4. Settle with the target static (its settle box, trojax.sim.settle's "box" geometry: every
   obstacle collides as its oriented bounding box, see there for why and what it costs), at most
   `settle.max_time` = 2 s (the batch runs until its slowest body rests: one box still sliding
   keeps every row stepping, so the budget is shorter than settle's default 3 s) and with the
   deepest `settle.contacts_per_body` = 8 x K contacts of each step (MJX emits 4 per box pair,
   touching or not: ~2,900 rows for 15 obstacles; 8 per body, enough for a box on the floor
   leaning on another, ran a later call 2.4-3.7x faster on the CPU with the same obstacles kept,
   experiments/bench_settle.py), then discard the obstacles that are not at rest, whose footprint touches the forbidden region, or
   that are outside the environment. Footprint test: the 2-D convex hull of the projected
   corners of the obstacle's settle box (which encloses the object) is separated from the
   region's polygon (separating-axis test on both polygons' edge normals: exact for convex
   polygons, any overlap counts, not only the centre); "outside": any footprint corner more than
   `edge_tolerance` = 2 mm beyond the interior, a corner more than 1 cm below the floor, or (shelf)
   above the top board's underside. The discarded are parked and the rest settle again from
   where they lay (`passes` = 2 settles in all), so that nothing rests on a removed obstacle; the
   last pass's discards are removed without another settle (they rarely exist: the second pass
   starts at rest).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from trojax.errors import TrojaxError
from trojax.scene.scene import EnvSpec, Scene
from trojax.sim.settle import SettleOptions, body_shapes, settler

KINDS = ("table", "shelf", "box")
TABLE_SIDE = (0.70, 1.00)
SHELF_LENGTH, SHELF_DEPTH, SHELF_HEIGHT = (0.80, 1.30), (0.20, 0.40), (0.35, 0.50)
BOX_SIDE, BOX_WALL = (0.70, 1.00), (0.25, 0.35)
SHELF_THICKNESS, BOX_THICKNESS = 0.02, 0.01
NUM_OBSTACLES = (15, 25)
_LAYER = 0.10  # m between release layers
_MAX_RELEASE = 0.60  # m, highest release height (table, box)


@dataclasses.dataclass(frozen=True)
class ClutterOptions:
  """Stage 3 settings (defaults as documented in the module docstring)."""

  margin: float = 0.005  # m, release clearance from the forbidden region
  tolerance: float = 0.001  # m, hand/arm penetration allowed into the environment
  edge_tolerance: float = 0.002  # m, footprint allowed beyond the interior
  target_margin: float = 0.02  # m, target footprint from the interior's edges
  placement_tries: int = 16
  shelf_jitter: float = np.pi / 6  # rad
  include_arm: bool = True
  include_open: bool = True
  drop_gap: float = 0.01  # m
  spread: tuple[float, float] = (0.08, 0.30)  # m, range of the per-row release spread
  passes: int = 2
  settle: SettleOptions = SettleOptions(geometry="box", max_time=2.0, contacts_per_body=8)


@dataclasses.dataclass(frozen=True)
class ClutterScene:
  """One cluttered scene for one grasp (`row` of the call's inputs)."""

  object_id: str
  env: EnvSpec
  T_world_object: np.ndarray  # (4,4)
  T_world_root: np.ndarray  # (4,4)
  q: np.ndarray  # (J,)
  row: int
  obstacle_ids: tuple[str, ...]
  T_world_obstacles: np.ndarray  # (K,4,4)
  forbidden: np.ndarray  # (V,2) the forbidden region's polygon (counter-clockwise)

  def scene(self, seed: int = 0) -> Scene:
    """The trojax.Scene (point clouds and geometry) of this clutter scene."""
    from trojax.data.objects import scene_object

    obs = [(scene_object(i), T) for i, T in zip(self.obstacle_ids, self.T_world_obstacles)]
    return Scene.make(scene_object(self.object_id), self.T_world_object, env=self.env, obstacles=obs, seed=seed)


# --------------------------------------------------------------------------- templates


def sample_env(rng: np.random.Generator, kind: str | None = None) -> EnvSpec:
  """An environment template of `kind` (or a uniformly drawn one) with dims in the paper's ranges."""
  kind = KINDS[int(rng.integers(len(KINDS)))] if kind is None else kind
  if kind == "table":
    s = rng.uniform(*TABLE_SIDE)
    return EnvSpec("table", (s, s))
  if kind == "shelf":
    return EnvSpec("shelf", (rng.uniform(*SHELF_DEPTH), rng.uniform(*SHELF_LENGTH), rng.uniform(*SHELF_HEIGHT),
                             SHELF_THICKNESS))
  if kind == "box":
    s = rng.uniform(*BOX_SIDE)
    return EnvSpec("box", (s, s, rng.uniform(*BOX_WALL), BOX_THICKNESS))
  raise TrojaxError(f"kind: expected one of {KINDS} or None, got {kind!r}")


def interior(env: EnvSpec) -> tuple[np.ndarray, np.ndarray, float]:
  """(lo (2,), hi (2,), ceiling z) of the footprint where things may stand."""
  d = env.dims
  if env.kind == "table":
    return -np.array(d[:2]) / 2, np.array(d[:2]) / 2, np.inf
  if env.kind == "box":
    return -np.array(d[:2]) / 2, np.array(d[:2]) / 2, np.inf
  if env.kind == "shelf":
    dx, wy, hz, _ = d
    return np.array([-dx / 2, -wy / 2]), np.array([dx / 2, wy / 2]), hz
  raise TrojaxError(f"env kind {env.kind!r}: clutter scenes need one of {KINDS}")


# --------------------------------------------------------------------------- 2-D geometry


def hull2d(points) -> np.ndarray:
  """(V,2) counter-clockwise convex hull of (N,2) points (qhull, or Andrew's monotone chain)."""
  p = np.unique(np.asarray(points, np.float64).reshape(-1, 2), axis=0)
  if len(p) < 3:
    return p
  if len(p) > 32:  # qhull (C) for the big clouds; the chain below for small or degenerate ones
    from scipy.spatial import ConvexHull, QhullError

    try:
      return p[ConvexHull(p).vertices]  # counter-clockwise in 2-D
    except QhullError:
      pass

  def half(pts):
    out = []
    for q in pts:
      while len(out) >= 2 and _cross(out[-2], out[-1], q) <= 0:
        out.pop()
      out.append(q)
    return out

  lower, upper = half(p), half(p[::-1])
  return np.array(lower[:-1] + upper[:-1])


def _cross(o, a, b) -> float:
  return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _normals(poly: np.ndarray) -> np.ndarray:
  e = np.roll(poly, -1, axis=0) - poly
  n = np.stack([e[:, 1], -e[:, 0]], axis=1)
  norm = np.linalg.norm(n, axis=1, keepdims=True)
  return n[norm[:, 0] > 1e-12] / norm[norm[:, 0] > 1e-12]


def polygon_gap(a: np.ndarray, b: np.ndarray) -> float:
  """Separation of two convex polygons along the best of their edge normals: > 0 apart (a lower
  bound on their distance), <= 0 overlapping or touching (separating-axis theorem)."""
  axes = np.concatenate([_normals(a) if len(a) >= 3 else np.zeros((0, 2)),
                         _normals(b) if len(b) >= 3 else np.zeros((0, 2))])
  if len(a) < 3 or len(b) < 3:  # a degenerate polygon (segment or point): add its own normals
    for p in (a, b):
      if len(p) == 2:
        axes = np.concatenate([axes, _normals(np.concatenate([p, p[::-1]]))])
    if not len(axes):
      axes = np.eye(2)
  pa, pb = a @ axes.T, b @ axes.T
  gap = np.maximum(pb.min(0) - pa.max(0), pa.min(0) - pb.max(0))
  return float(gap.max())


def point_polygon_distance(points, poly: np.ndarray) -> np.ndarray:
  """(N,) signed distance of (N,2) points to a convex CCW polygon (negative inside)."""
  p = np.asarray(points, np.float64).reshape(-1, 2)
  a, b = poly, np.roll(poly, -1, axis=0)
  ab = b - a
  t = np.clip(np.einsum("nvi,vi->nv", p[:, None] - a, ab) / np.maximum(np.sum(ab * ab, 1), 1e-24), 0, 1)
  closest = a + t[..., None] * ab
  dist = np.linalg.norm(p[:, None] - closest, axis=-1).min(1)
  inside = (np.einsum("vi,nvi->nv", np.stack([-ab[:, 1], ab[:, 0]], 1), p[:, None] - a) >= 0).all(1)
  return np.where(inside, -dist, dist)


# --------------------------------------------------------------------------- placement


def _yaw_about(T, psi, origin_xy):
  c, s = np.cos(psi), np.sin(psi)
  W = np.eye(4)
  W[:2, :2] = [[c, -s], [s, c]]
  o = np.array([origin_xy[0], origin_xy[1], 0.0])
  W[:3, 3] = o - W[:3, :3] @ o
  return W @ T


def _translate(T, xy):
  W = np.eye(4)
  W[:2, 3] = xy
  return W @ T


def _hand_links(hand, T_world_root, q_rows):
  """(4,4), (n,J) -> (n,L,4,4) world link poses."""
  from trojax.data.tabletop import root_frame_links

  return T_world_root[None, None] @ root_frame_links(hand, q_rows)


def _arm_direction(hand, T_world_root) -> np.ndarray:
  return -(T_world_root @ hand.T_root_palm)[:3, 2]  # from the palm toward the arm


def _place(rng, hand, shapes, obj_vertices, T_obj, T_root, q, env, opt: ClutterOptions):
  """A placement (T_world_object, T_world_root) of one row, or None."""
  from trojax.sim.penetration import env_depth

  from trojax.data.tabletop import root_frame_links

  lo, hi, ceiling = interior(env)
  lo, hi = lo + opt.target_margin, hi - opt.target_margin
  o = T_obj[:2, 3]
  links = root_frame_links(hand, q[None])  # (1,L,4,4), the same for every try
  for _ in range(opt.placement_tries):
    psi = rng.uniform(0, 2 * np.pi)
    if env.kind == "shelf":
      d = _arm_direction(hand, T_root)
      if np.hypot(d[0], d[1]) > 0.5:  # more than 30 degrees from vertical
        psi = np.pi - np.arctan2(d[1], d[0]) + rng.uniform(-opt.shelf_jitter, opt.shelf_jitter)
    To, Tr = _yaw_about(T_obj, psi, o), _yaw_about(T_root, psi, o)
    v = obj_vertices @ To[:3, :3].T + To[:3, 3]
    if v[:, 2].max() > ceiling - opt.target_margin:
      return None
    vmin, vmax = v[:, :2].min(0), v[:, :2].max(0)
    low, high = lo - vmin, hi - vmax  # translations that keep the footprint inside
    if np.any(low > high):
      return None
    shift = rng.uniform(low, high)
    To, Tr = _translate(To, shift), _translate(Tr, shift)
    if env_depth(shapes, Tr[None, None] @ links, env)[0] <= opt.tolerance:
      return To, Tr
  return None


def forbidden_region(hand, region_shapes, obj_vertices, T_world_object, T_world_root, q, *,
                     include_open: bool = True) -> np.ndarray:
  """(V,2) the CCW 2-D hull of the target's and the hand's points (see the module docstring)."""
  from trojax.sim.check import _default_signs
  from trojax.sim.closing import protocol_targets
  from trojax.sim.penetration import surface_points

  qs = [np.asarray(q, np.float64)]
  if include_open:
    qs.append(np.asarray(protocol_targets(hand, qs[0], _default_signs(hand))[0], np.float64))
  hand_pts = surface_points(region_shapes, _hand_links(hand, T_world_root, np.stack(qs))).reshape(-1, 3)
  obj_pts = obj_vertices @ T_world_object[:3, :3].T + T_world_object[:3, 3]
  return hull2d(np.concatenate([hand_pts, obj_pts])[:, :2])


def _release(rng, radii, region, centre, env, opt: ClutterOptions):
  """Body-frame centres (K,3) and rotations (K,3,3) at release; placed (K,) bool."""
  from trojax.data.tabletop import random_rotations

  lo, hi, ceiling = interior(env)
  K = len(radii)
  centres, placed = np.zeros((K, 3)), np.zeros(K, bool)
  top = min(_MAX_RELEASE, ceiling)
  spread = rng.uniform(*opt.spread)
  for k in rng.permutation(K):
    r = radii[k] + opt.drop_gap
    a, b = lo + r, hi - r
    if np.any(a > b):
      continue
    z = r
    while z <= top - r + 1e-9 and not placed[k]:
      # 100 candidates at once; the first that fits is taken (as if tried one by one).
      xy = centre + rng.normal(0.0, spread, (100, 2))
      p = np.concatenate([xy, z + rng.uniform(0, 0.02, (100, 1))], axis=1)
      fits = np.all((xy >= a) & (xy <= b), axis=1)
      fits[fits] = point_polygon_distance(xy[fits], region) > r + opt.margin
      others = np.flatnonzero(placed)
      if len(others):
        gap = np.linalg.norm(p[:, None] - centres[others][None], axis=-1) - radii[others][None]
        fits &= np.all(gap > r + opt.drop_gap, axis=1)
      if fits.any():
        centres[k], placed[k] = p[int(np.argmax(fits))], True
      z += _LAYER
  return centres, random_rotations(rng, K), placed


# --------------------------------------------------------------------------- the scenes


def build_scenes(hand, object_id: str, T_world_object, T_world_root, q, *, kind: str | None = None,
                 env: EnvSpec | None = None, obstacle_ids=None, pool="primitives", num_obstacles=None,
                 seed: int = 0, description=None, sim_options=None, pad_to: int | None = None,
                 options: ClutterOptions = ClutterOptions()) -> list[ClutterScene | None]:
  """B clutter scenes for B stage-2 rows of one target: T_world_object (B,4,4) resting poses,
  T_world_root (B,4,4) and q (B,J) the grasps in them. One environment (`env`, or drawn from
  `kind`) and one obstacle set (`obstacle_ids`, or `num_obstacles` drawn from `pool`) per call.
  pad_to: settle in a model of at least this many bodies, the extra ones parked (trojax.sim.settle),
  so that calls drawing 15-25 obstacles share one compiled program per environment kind."""
  from trojax.data.objects import object_set, scene_object
  from trojax.sim.check import _check_grasps_input, _hand
  from trojax.sim.penetration import hand_shapes

  hand = _hand(hand)
  rng = np.random.default_rng(seed)
  T_wr, qs = _check_grasps_input(hand, T_world_root, q)
  T_wo = np.asarray(T_world_object, np.float64)
  if T_wo.shape != T_wr.shape or not np.isfinite(T_wo).all():
    raise TrojaxError(f"T_world_object: expected finite poses of shape {T_wr.shape}, got {T_wo.shape}")
  env = sample_env(rng, kind) if env is None else env
  interior(env)
  if obstacle_ids is None:
    ids = object_set(pool) if isinstance(pool, str) else tuple(pool)
    if not ids:
      raise TrojaxError("pool: no obstacle ids")
    K = int(rng.integers(NUM_OBSTACLES[0], NUM_OBSTACLES[1] + 1)) if num_obstacles is None else int(num_obstacles)
    obstacle_ids = tuple(ids[int(i)] for i in rng.integers(len(ids), size=K))
  obstacle_ids = tuple(obstacle_ids)
  target = scene_object(object_id)
  shapes = hand_shapes(hand, description, sim_options, arm=True)
  region_shapes = shapes if options.include_arm else hand_shapes(hand, description, sim_options, arm=False)
  obj_vertices = np.asarray(target.mesh.convex_hull.vertices, np.float64)

  B = len(T_wr)
  placed = [_place(rng, hand, shapes, obj_vertices, T_wo[b], T_wr[b], qs[b], env, options) for b in range(B)]
  ok = [b for b in range(B) if placed[b] is not None]
  out: list[ClutterScene | None] = [None] * B
  if not ok:
    return out
  regions = {b: forbidden_region(hand, region_shapes, obj_vertices, placed[b][0], placed[b][1], qs[b],
                                 include_open=options.include_open) for b in ok}
  if not obstacle_ids:
    for b in ok:
      out[b] = ClutterScene(object_id, env, placed[b][0], placed[b][1], qs[b], b, (), np.zeros((0, 4, 4)), regions[b])
    return out
  obstacles = [scene_object(i) for i in obstacle_ids]
  pad = [obstacles[k % len(obstacles)] for k in range(max(0, (pad_to or 0) - len(obstacles)))]
  s = settler(obstacles + pad, env, [target], options.settle)
  kept, T_obs = _settle_rows(rng, s, len(obstacles), target, [placed[b][0] for b in ok], [regions[b] for b in ok],
                             env, options, B)
  for j, b in enumerate(ok):
    idx = np.flatnonzero(kept[j])
    out[b] = ClutterScene(object_id, env, placed[b][0], placed[b][1], qs[b], b,
                          tuple(obstacle_ids[i] for i in idx), T_obs[j, idx], regions[b])
  return out


def _local_vertices(obj, mode: str) -> np.ndarray:
  """(V,3) vertices of the obstacle's settle shapes in its object frame."""
  from trojax.hand.features import geometry_mesh

  T, shapes = body_shapes(obj, mode)
  v = np.concatenate([np.asarray(geometry_mesh(g).vertices, np.float64) for g in shapes])
  return v @ T[:3, :3].T + T[:3, 3]


def _settle_rows(rng, s, K: int, target, T_targets, regions, env, opt: ClutterOptions, batch: int):
  """Release, settle and filter the first K bodies of `s` (the obstacles; any others stay
  parked) for every placed row -> kept (n,K), T (n,K,4,4)."""
  n, M = len(T_targets), s.num_bodies
  radii = np.linalg.norm(s.extents[:K], axis=1) / 2
  target_ext = _local_vertices(target, opt.settle.geometry)
  park = np.stack([s.park_pose(k) for k in range(M)])
  T0, alive = np.tile(park, (n, 1, 1, 1)), np.zeros((n, M), bool)
  for j in range(n):
    target_xy = (target_ext @ T_targets[j][:3, :3].T + T_targets[j][:3, 3])[:, :2]
    keep_out = hull2d(np.concatenate([regions[j], target_xy]))
    c, R, ok = _release(rng, radii, keep_out, T_targets[j][:2, 3], env, opt)
    T_body = np.tile(np.eye(4), (K, 1, 1))
    T_body[:, :3, :3], T_body[:, :3, 3] = R, c
    idx = np.flatnonzero(ok)  # of the first K bodies; the rest stay parked
    T0[j, idx] = (T_body @ np.linalg.inv(s.T_object_body[:K]))[idx]
    alive[j, idx] = True
  local = [_local_vertices(o, opt.settle.geometry) for o in s.bodies]
  pad = np.arange(batch) % n  # a fixed batch size: one compile per call size
  Ts = np.stack(T_targets)[:, None]
  T = T0
  for p in range(max(1, opt.passes)):
    res = s(T[pad], Ts[pad])
    T = res.T_world[:n]
    good = alive & res.at_rest[:n] & _valid(T, local, regions, env, opt)
    dropped = alive & ~good
    alive = good
    T = np.where(alive[..., None, None], T, park[None])
    if not dropped.any():
      break
  return alive[:, :K], T[:, :K]


def valid_obstacles(T_world_obstacles, obstacles, region, env: EnvSpec,
                    options: ClutterOptions = ClutterOptions()) -> np.ndarray:
  """(K,) which obstacles (ids or SceneObjects at T_world_obstacles (K,4,4)) keep clear of the
  forbidden `region` (V,2) and inside `env` (step 4's footprint test; rest is not tested)."""
  from trojax.data.objects import scene_object

  objs = [scene_object(o) if isinstance(o, str) else o for o in obstacles]
  local = [_local_vertices(o, options.settle.geometry) for o in objs]
  T = np.asarray(T_world_obstacles, np.float64)[None]
  return _valid(T, local, [np.asarray(region, np.float64)], env, options)[0]


def _valid(T, local, regions, env, opt: ClutterOptions) -> np.ndarray:
  """(n,K) obstacles outside the forbidden region and inside the environment."""
  lo, hi, ceiling = interior(env)
  n, K = T.shape[:2]
  out = np.zeros((n, K), bool)
  for j in range(n):
    for k in range(K):
      if not np.isfinite(T[j, k]).all():
        continue
      v = local[k] @ T[j, k, :3, :3].T + T[j, k, :3, 3]
      inside = np.all(v[:, :2] >= lo - opt.edge_tolerance) and np.all(v[:, :2] <= hi + opt.edge_tolerance)
      height = v[:, 2].min() > -0.01 and v[:, 2].max() < ceiling + opt.edge_tolerance
      out[j, k] = inside and height and polygon_gap(hull2d(v[:, :2]), regions[j]) > 0.0
  return out
