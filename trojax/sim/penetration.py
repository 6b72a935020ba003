"""How deep a hand (and its arm proxy) sits in static environment parts, on the simulator's shapes.

Stage 2 (table) and stage 3 (walls, shelf boards) reject grasps whose hand or arm penetrates the
environment, because trojax.sim.check's clutter protocol fails them at once (> 2 mm,
MAX_PEN_ENV). The test here runs on exactly the shapes that check collides (`hand_shapes`:
trojax.sim.build's choices: meshes fitted to boxes/capsules/spheres, cylinders as capsules or
boxes, the arm capsule of `arm_capsule`), and it is exact, not sampled:
* against a plane (table, floors): the signed distance of each primitive's support point along
  the plane normal (box: centre minus the projected half extents; sphere: centre minus radius;
  capsule: the lower end minus radius; hull vertices for hand_geometry="hull");
* against a box part: sphere, r - signed distance of the centre to the box; capsule, r - the
  minimum over its segment of that signed distance (a convex function of the segment parameter,
  minimised by golden-section search to 1e-8 of the length); box, the separating-axis overlap
  (15 axes), which for two boxes is the exact minimum translation distance; hull vertices (the
  "hull" hand option only), the deepest vertex, a lower bound.
Depth > 0 is penetration; <= 0 means apart (for spheres and capsules the negated gap; for boxes
a lower bound on it). Host side, numpy float64, vectorised over rows.

`surface_points` gives the vertices of every shape's mesh (trojax.hand.features.geometry_mesh,
the arm included) in the world: the "hand points" that stage 3 projects into its forbidden region.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from trojax.errors import TrojaxError
from trojax.hand.description import Geometry


@dataclasses.dataclass(frozen=True, eq=False)
class HandShapes:
  """A hand's collision shapes grouped by kind, each in its link's frame (link 0: the root)."""

  box_link: np.ndarray  # (Nb,) int
  box_T: np.ndarray  # (Nb,4,4)
  box_half: np.ndarray  # (Nb,3)
  sphere_link: np.ndarray  # (Ns,)
  sphere_c: np.ndarray  # (Ns,3)
  sphere_r: np.ndarray  # (Ns,)
  capsule_link: np.ndarray  # (Nc,)
  capsule_a: np.ndarray  # (Nc,3) segment ends
  capsule_b: np.ndarray  # (Nc,3)
  capsule_r: np.ndarray  # (Nc,)
  point_link: np.ndarray  # (Np,) hull vertices (hand_geometry="hull")
  point: np.ndarray  # (Np,3)
  surface_link: np.ndarray  # (M,) mesh vertices of every shape, for projections
  surface: np.ndarray  # (M,3)


def _sim_geometry(g: Geometry, opt) -> Geometry:
  """The primitive (or hull) trojax.sim.build makes of a hand Geometry."""
  from trojax.sim.build import fit_primitive

  if g.kind == "mesh" and opt.hand_geometry == "fit":
    g = fit_primitive(g)
  if g.kind == "cylinder":
    r, l = np.asarray(g.size, np.float64)
    if l >= 2 * r:
      return Geometry("capsule", g.T_link_geom, np.array([r, l - 2 * r]))
    return Geometry("box", g.T_link_geom, np.array([2 * r, 2 * r, l]))
  return g


def hand_shapes(hand, desc=None, opt=None, *, arm: bool = True) -> HandShapes:
  """The simulated collision shapes of `hand` (and its arm proxy), cached per hand object."""
  from trojax.sim.build import SimOptions
  from trojax.sim.check import _description

  opt = SimOptions() if opt is None else opt
  key = (id(hand), id(desc), opt, arm)
  if key not in _SHAPES:
    _SHAPES[key] = (hand, desc, _hand_shapes(hand, _description(hand, desc), opt, arm))
  return _SHAPES[key][2]


_SHAPES: dict = {}


def _hand_shapes(hand, desc, opt, arm: bool) -> HandShapes:
  from trojax.hand.features import geometry_mesh
  from trojax.scene.objects import hull_vertices
  from trojax.sim.build import arm_capsule

  if tuple(desc.links) != tuple(hand.link_names):
    raise TrojaxError(f"description: its links do not match hand {hand.name!r}'s")
  shapes = [(i, _sim_geometry(g, opt)) for i, name in enumerate(hand.link_names)
            for g in desc.geometry.get(name, ())]
  if arm:
    p0, p1, r = arm_capsule(hand, desc, opt)
    shapes.append((0, _capsule_geometry(p0, p1, r)))
  rows = {k: [] for k in ("box", "sphere", "capsule", "point", "surface")}
  for i, g in shapes:
    T, s = np.asarray(g.T_link_geom, np.float64), np.asarray(g.size, np.float64)
    if g.kind == "box":
      rows["box"].append((i, T, s / 2))
    elif g.kind == "sphere":
      rows["sphere"].append((i, T[:3, 3], s[0]))
    elif g.kind == "capsule":
      rows["capsule"].append((i, T[:3, 3] + T[:3, 2] * s[1] / 2, T[:3, 3] - T[:3, 2] * s[1] / 2, s[0]))
    elif g.kind == "mesh":
      v, _ = hull_vertices(np.asarray(geometry_mesh(g).vertices), opt.hand_hull_vertices)
      rows["point"] += [(i, p) for p in v]
    else:
      raise TrojaxError(f"hand {hand.name!r}: unsupported collision geometry {g.kind!r}")
    rows["surface"] += [(i, p) for p in np.asarray(geometry_mesh(g).vertices, np.float64)]

  def col(kind, j, shape):
    vals = [r[j] for r in rows[kind]]
    return np.asarray(vals, np.float64).reshape((len(vals),) + shape)

  def links(kind):
    return np.asarray([r[0] for r in rows[kind]], np.int64)

  return HandShapes(links("box"), col("box", 1, (4, 4)), col("box", 2, (3,)),
                    links("sphere"), col("sphere", 1, (3,)), col("sphere", 2, ()),
                    links("capsule"), col("capsule", 1, (3,)), col("capsule", 2, (3,)), col("capsule", 3, ()),
                    links("point"), col("point", 1, (3,)), links("surface"), col("surface", 1, (3,)))


def _capsule_geometry(p0, p1, r) -> Geometry:
  """A capsule Geometry (local z along p0 -> p1) from its segment ends."""
  p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
  z = p1 - p0
  L = float(np.linalg.norm(z))
  z = z / L
  x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
  x /= np.linalg.norm(x)
  T = np.eye(4)
  T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
  T[:3, 3] = (p0 + p1) / 2
  return Geometry("capsule", T, np.array([r, L]))


# --------------------------------------------------------------------------- world placement


def _apply(T_links, link, p):
  """(N,L,4,4) link poses, (n,) links, (n,3) points in link frames -> (N,n,3) world points."""
  T = T_links[:, link]
  return np.einsum("nkij,kj->nki", T[..., :3, :3], p) + T[..., :3, 3]


def surface_points(shapes: HandShapes, T_links) -> np.ndarray:
  """(N,L,4,4) world link poses -> (N,M,3) vertices of every collision shape (arm included)."""
  return _apply(np.asarray(T_links, np.float64), shapes.surface_link, shapes.surface)


def _world(shapes: HandShapes, T_links):
  T = np.asarray(T_links, np.float64)
  Tb = T[:, shapes.box_link] @ shapes.box_T
  return dict(box_c=Tb[..., :3, 3], box_R=Tb[..., :3, :3], box_half=shapes.box_half,
              sphere_c=_apply(T, shapes.sphere_link, shapes.sphere_c), sphere_r=shapes.sphere_r,
              cap_a=_apply(T, shapes.capsule_link, shapes.capsule_a),
              cap_b=_apply(T, shapes.capsule_link, shapes.capsule_b), cap_r=shapes.capsule_r,
              point=_apply(T, shapes.point_link, shapes.point))


def _max(*parts, n: int) -> np.ndarray:
  vals = [p.max(axis=1) for p in parts if p.shape[1]]
  return np.max(np.stack(vals), axis=0) if vals else np.full(n, -np.inf)


# --------------------------------------------------------------------------- depths


def plane_depth(shapes: HandShapes, T_links, normal=(0.0, 0.0, 1.0), origin=(0.0, 0.0, 0.0)) -> np.ndarray:
  """(N,) deepest penetration (m) of the shapes below the plane through `origin` with `normal`."""
  w = _world(shapes, T_links)
  n = np.asarray(normal, np.float64)
  n = n / np.linalg.norm(n)
  o = np.asarray(origin, np.float64)
  N = np.asarray(T_links).shape[0]
  box = -((w["box_c"] - o) @ n - np.sum(w["box_half"] * np.abs(np.einsum("nkji,j->nki", w["box_R"], n)), -1))
  sph = -((w["sphere_c"] - o) @ n - w["sphere_r"])
  cap = -(np.minimum((w["cap_a"] - o) @ n, (w["cap_b"] - o) @ n) - w["cap_r"])
  pts = -((w["point"] - o) @ n)
  return _max(box, sph, cap, pts, n=N)


def _sd_box(p, half):
  """Signed distance of points p (..., 3) (box frame) to a box of half extents `half` (3,)."""
  q = np.abs(p) - half
  outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
  return outside + np.minimum(q.max(-1), 0.0)


def box_depth(shapes: HandShapes, T_links, T_world_box, size) -> np.ndarray:
  """(N,) deepest penetration (m) of the shapes into a box (full side lengths `size`)."""
  w = _world(shapes, T_links)
  Tb = np.asarray(T_world_box, np.float64)
  R, c, half = Tb[:3, :3], Tb[:3, 3], np.asarray(size, np.float64) / 2
  N = np.asarray(T_links).shape[0]

  def local(p):
    return (p - c) @ R

  sph = w["sphere_r"] - _sd_box(local(w["sphere_c"]), half)
  cap = w["cap_r"] - _segment_sd_box(local(w["cap_a"]), local(w["cap_b"]), half)
  pts = -_sd_box(local(w["point"]), half)
  box = _sat_depth(local(w["box_c"]), np.einsum("ji,nkjl->nkil", R, w["box_R"]), w["box_half"], half)
  return _max(box, sph, cap, pts, n=N)


def _segment_sd_box(a, b, half, iterations: int = 48) -> np.ndarray:
  """min over t in [0,1] of the box signed distance of a + t (b - a): golden-section search (the
  signed distance to a convex set is convex along a line)."""
  g = (np.sqrt(5.0) - 1) / 2
  lo, hi = np.zeros(a.shape[:-1]), np.ones(a.shape[:-1])

  def f(t):
    return _sd_box(a + t[..., None] * (b - a), half)

  x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
  f1, f2 = f(x1), f(x2)
  for _ in range(iterations):
    left = f1 < f2  # the minimum lies in [lo, x2]
    hi = np.where(left, x2, hi)
    lo = np.where(left, lo, x1)
    x1n, x2n = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = f(x1n), f(x2n)
    x1, x2 = x1n, x2n
  return np.minimum(np.minimum(f(lo), f(hi)), np.minimum(f1, f2))


def _sat_depth(c, R, half_a, half_b) -> np.ndarray:
  """Box A (centre c (N,n,3), axes R (N,n,3,3) columns, half_a (n,3)) in the frame of box B
  (axis-aligned, half_b (3,)): the smallest overlap over the 15 separating axes (N,n)."""
  if c.shape[1] == 0:
    return np.zeros(c.shape[:2])
  A = np.swapaxes(R, -1, -2)  # (N,n,3 axes,3)
  Bax = np.broadcast_to(np.eye(3), A.shape)
  cross = np.cross(A[..., :, None, :], Bax[..., None, :, :]).reshape(A.shape[:-2] + (9, 3))
  axes = np.concatenate([A, Bax, cross], axis=-2)  # (N,n,15,3)
  norm = np.linalg.norm(axes, axis=-1)
  ok = norm > 1e-9
  L = axes / np.where(ok, norm, 1.0)[..., None]
  ra = np.sum(half_a[None, :, None, :] * np.abs(np.einsum("nkla,nkia->nkli", L, A)), -1)
  rb = np.sum(half_b * np.abs(L), -1)
  overlap = ra + rb - np.abs(np.einsum("nkla,nka->nkl", L, c))
  return np.where(ok, overlap, np.inf).min(-1)


def env_depth(shapes: HandShapes, T_links, env) -> np.ndarray:
  """(N,) deepest penetration (m) into any part of an EnvSpec (planes and boxes, world frame)."""
  N = np.asarray(T_links).shape[0]
  out = np.full(N, -np.inf)
  for _, g in env.shapes():
    T = np.asarray(g.T_link_geom, np.float64)
    if g.kind == "plane":
      d = plane_depth(shapes, T_links, T[:3, 2], T[:3, 3])
    elif g.kind == "box":
      d = box_depth(shapes, T_links, T, g.size)
    else:
      raise TrojaxError(f"environment part of kind {g.kind!r}: not supported by the penetration test")
    out = np.maximum(out, d)
  return out
