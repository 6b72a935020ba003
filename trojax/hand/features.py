"""Per-link features for the graph: surface points, BPS, centroid, radius and the link footprint.

REFERENCE.md §2 and supplementary D.2. Graph links are the links that have geometry (fingertip
frames and other empty links stay in `HandModel.link_names` but not in the graph), padded to
`max_links` (25) with a mask. Everything here is host-side numpy, computed once per hand.

The footprint (not published; our design) tells apart links of the same shape:
  F_pos (7): the link origin in the rest pose, in the palm frame, /0.1 m (3); the origin of the
             link's finger base (the first link below the root on its chain), same units (3); the
             finger's ordinal around the palm (by azimuth about the palm normal) in [0, 1] (1).
  F_kin (8): depth (number of movable joints from the root) / 4 (1); the link's joint axis at rest
             in the palm frame (3); that joint's limits (2, 0 when fixed); whether the link is a
             leaf of the graph (1); the hand's finger count / 5 (1).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np

from trojax.errors import TrojaxError
from trojax.hand.description import Geometry, HandDescription

NUM_BPS = 124
NUM_POS, NUM_KIN = 7, 8
BPS_SEED = 20240917  # fixed once; changing it invalidates every trained checkpoint


def bps_basis(num: int = NUM_BPS, seed: int = BPS_SEED) -> np.ndarray:
  """(B,3) points uniform inside the unit ball, the same on every machine."""
  rng = np.random.default_rng(seed)
  d = rng.normal(size=(num, 3))
  d /= np.linalg.norm(d, axis=1, keepdims=True)
  return d * rng.uniform(size=(num, 1)) ** (1.0 / 3.0)


@dataclasses.dataclass(frozen=True)
class LinkFeatures:
  """Padded graph-link features; G = max_links, N = points per link."""

  link_index: np.ndarray  # (G,) int, index into HandModel.link_names (0 where padded)
  mask: np.ndarray  # (G,) bool, True for real links
  points: np.ndarray  # (G,N,3) surface points in the link frame
  bps: np.ndarray  # (G,B)
  centroid: np.ndarray  # (G,3) in the link frame
  radius: np.ndarray  # (G,)
  pos: np.ndarray  # (G,NUM_POS) F_pos
  kin: np.ndarray  # (G,NUM_KIN) F_kin


jax.tree_util.register_dataclass(
    LinkFeatures, data_fields=[f.name for f in dataclasses.fields(LinkFeatures)], meta_fields=[])


def geometry_mesh(g: Geometry):
  """One shape as a trimesh in the link frame."""
  import trimesh

  if g.kind == "box":
    m = trimesh.creation.box(extents=g.size)
  elif g.kind == "sphere":
    m = trimesh.creation.icosphere(subdivisions=2, radius=float(g.size[0]))
  elif g.kind == "cylinder":
    m = trimesh.creation.cylinder(radius=float(g.size[0]), height=float(g.size[1]), sections=16)
  elif g.kind == "capsule":
    m = trimesh.creation.capsule(height=float(g.size[1]), radius=float(g.size[0]), count=[12, 12])
  elif g.vertices is not None:
    m = trimesh.Trimesh(g.vertices, g.faces, process=False)
  else:
    m = _load_mesh(g.mesh_path)
    m = m.copy()
    m.apply_scale(g.scale)
  m = m.copy()
  m.apply_transform(g.T_link_geom)
  return m


_MESH_CACHE: dict[str, object] = {}


def _load_mesh(path: str):
  import trimesh

  if path not in _MESH_CACHE:
    try:
      _MESH_CACHE[path] = trimesh.load(path, force="mesh", process=False)
    except Exception as e:
      raise TrojaxError(f"mesh file {path!r} could not be read: {e}") from None
  return _MESH_CACHE[path]


def link_mesh(desc: HandDescription, link: str):
  """All shapes of a link merged into one trimesh (link frame), or None without geometry."""
  import trimesh

  shapes = [geometry_mesh(g) for g in desc.geometry.get(link, ())]
  shapes = [s for s in shapes if len(s.faces)]
  return trimesh.util.concatenate(shapes) if shapes else None


def surface_points(mesh, num: int, seed: int) -> np.ndarray:
  """(num,3) area-weighted surface samples; the seed makes them reproducible."""
  import trimesh

  pts, _ = trimesh.sample.sample_surface(mesh, num, seed=seed)
  return np.asarray(pts, dtype=np.float64)


def bps_feature(points: np.ndarray, centroid: np.ndarray, radius: float, basis: np.ndarray) -> np.ndarray:
  """(N,3) -> (B,): distance from each basis point to the nearest normalised surface point."""
  unit = (points - centroid) / max(radius, 1e-9)
  d = np.linalg.norm(basis[:, None, :] - unit[None, :, :], axis=-1)
  return d.min(axis=1)


def link_features(desc: HandDescription, hand, *, max_links: int = 25, num_points: int = 128,
                  seed: int = 0) -> LinkFeatures:
  """Features of every link with geometry, padded to `max_links`."""
  from trojax.hand.model import jit_forward_kinematics

  graph = [(i, name) for i, name in enumerate(hand.link_names) if link_mesh(desc, name) is not None]
  if not graph:
    raise TrojaxError(f"hand {hand.name!r}: no link has geometry; nothing to put in the graph")
  if len(graph) > max_links:
    raise TrojaxError(f"hand {hand.name!r} has {len(graph)} links with geometry, more than "
                      f"max_links={max_links}; raise the limit or merge links")
  T_palm_link = np.linalg.inv(hand.T_root_palm) @ np.asarray(
      jit_forward_kinematics(hand, np.eye(4), hand.rest.astype(np.float32)), dtype=np.float64)
  G, basis = max_links, bps_basis()
  out = {k: np.zeros(s) for k, s in (("points", (G, num_points, 3)), ("bps", (G, NUM_BPS)),
                                     ("centroid", (G, 3)), ("radius", (G,)), ("pos", (G, NUM_POS)),
                                     ("kin", (G, NUM_KIN)))}
  index, mask = np.zeros(G, np.int32), np.zeros(G, bool)
  fingers = _fingers(hand, T_palm_link)
  graph_set = {i for i, _ in graph}
  for g, (i, name) in enumerate(graph):
    pts = surface_points(link_mesh(desc, name), num_points, seed + _shape_seed(desc.geometry[name]))
    c = pts.mean(axis=0)
    r = float(np.linalg.norm(pts - c, axis=1).max())
    out["points"][g], out["centroid"][g], out["radius"][g] = pts, c, r
    out["bps"][g] = bps_feature(pts, c, r, basis)
    out["pos"][g], out["kin"][g] = _footprint(hand, i, T_palm_link, fingers, graph_set)
    index[g], mask[g] = i, True
  return LinkFeatures(index, mask, **out)


def _shape_seed(shapes) -> int:
  """A seed from the shapes themselves, so links of identical geometry (Allegro's three long
  fingers) get identical samples and identical BPS: what tells them apart must be the footprint."""
  import zlib

  key = [(g.kind, np.round(g.T_link_geom, 6).tolist(), np.round(g.size, 6).tolist(),
          Path(g.mesh_path).name if g.mesh_path else None, np.round(g.scale, 6).tolist(),
          None if g.vertices is None else (len(g.vertices), float(np.round(g.vertices.sum(), 6))))
         for g in shapes]
  return zlib.crc32(repr(key).encode()) % (2**31)


def _fingers(hand, T_palm_link) -> dict[int, float]:
  """Finger base link -> ordinal in [0, 1] by azimuth of its origin about the palm normal."""
  bases = sorted({hand.chain_base(i) for i in range(1, hand.num_links)})
  az = {b: np.arctan2(T_palm_link[b, 1, 3], T_palm_link[b, 0, 3]) for b in bases}
  ranked = sorted(bases, key=lambda b: az[b])
  return {b: k / max(len(ranked) - 1, 1) for k, b in enumerate(ranked)}


def _is_ancestor(hand, a: int, k: int) -> bool:
  while k > 0:
    k = hand.parent[k]
    if k == a:
      return True
  return False


def _footprint(hand, i: int, T_palm_link, fingers, graph_set) -> tuple[np.ndarray, np.ndarray]:
  base = hand.chain_base(i)
  depth, j = 0, i
  while j > 0:
    depth += hand.kind[j] != 0
    j = hand.parent[j]
  pos = np.concatenate([T_palm_link[i, :3, 3] / 0.1, T_palm_link[base, :3, 3] / 0.1,
                        [fingers.get(base, 0.0)]])
  axis = np.zeros(3)
  limits = np.zeros(2)
  if i > 0 and hand.kind[i] != 0:
    # The joint frame's rotation equals the parent's rotation times the origin's at any value.
    R_joint = T_palm_link[hand.parent[i], :3, :3] @ hand.origin[i, :3, :3]
    axis = R_joint @ hand.axis[i]
    s = hand.source[i]
    limits = np.array([hand.lower[s], hand.upper[s]]) * hand.multiplier[i] + hand.offset[i]
  leaf = not any(_is_ancestor(hand, i, k) for k in graph_set)
  kin = np.concatenate([[depth / 4.0], axis, np.sort(limits), [float(leaf)],
                        [len(fingers) / 5.0]])
  return pos, kin
