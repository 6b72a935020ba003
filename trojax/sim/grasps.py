"""Hand-made grasps for tests, demos and benchmarks (host side, not a grasp synthesiser).

* `palm_pose`: the wrist pose that puts the canonical palm frame at a point, its normal (+z, the
  approach direction) along a given direction and its +x (toward the fingers) along another.
* `close_until_contact`: from an open pose, closes each finger along its closing directions
  (trojax.sim.closing), all its closing joints moving the same fraction of the way to their
  limits, and stops each finger at its last sampled pose whose link surface points stay out of
  the object's convex hull (more than `tolerance` inside counts as contact).
* `approach_grasps`: palms facing the object from random directions, fingers closed until
  contact; for throughput measurements, where what matters is a realistic contact load.
* `with_controls`: a grasp followed by the three variants the protocols must reject.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from trojax.errors import TrojaxError


def palm_pose(hand, origin, approach, fingers) -> np.ndarray:
  """(4,4) T_world_root with the palm frame at `origin`, +z along `approach`, +x along the part
  of `fingers` perpendicular to it."""
  z = np.asarray(approach, np.float64)
  z = z / np.linalg.norm(z)
  x = np.asarray(fingers, np.float64)
  x = x - np.dot(x, z) * z
  if np.linalg.norm(x) < 1e-9:
    raise TrojaxError("fingers: must not be parallel to approach")
  x /= np.linalg.norm(x)
  T_world_palm = np.eye(4)
  T_world_palm[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
  T_world_palm[:3, 3] = origin
  return T_world_palm @ np.linalg.inv(hand.T_root_palm)


def _hull_halfspaces(scene) -> tuple[np.ndarray, np.ndarray]:
  """(F,3) outward normals and (F,) offsets of the target's hull in the world: n.p <= b inside."""
  from scipy.spatial import ConvexHull

  scene.require_geometry("close_until_contact")
  T = scene.T_world_object
  v = np.asarray(scene.target.mesh.convex_hull.vertices) @ T[:3, :3].T + T[:3, 3]
  eq = ConvexHull(v).equations  # [n, -b] with n.p - b <= 0 inside
  return eq[:, :3], -eq[:, 3]


_FK: dict = {}


def _fk(hand):
  """jit(vmap) forward kinematics over q for a fixed wrist, cached per hand."""
  from trojax.hand.model import forward_kinematics

  if id(hand) not in _FK:
    _FK[id(hand)] = (hand, jax.jit(jax.vmap(lambda T, q: forward_kinematics(hand, T, q), in_axes=(None, 0))))
  return _FK[id(hand)][1]


def sim_link_points(hand, desc, num: int = 128) -> tuple[np.ndarray, np.ndarray]:
  """(G,) link indices and (G,num,3) surface points of the geometry the simulator collides
  (meshes replaced by their fitted primitives, trojax.sim.build.fit_primitive), link frames."""
  import trimesh

  from trojax.hand.features import geometry_mesh
  from trojax.sim.build import fit_primitive

  links, pts = [], []
  for i, name in enumerate(hand.link_names):
    shapes = [geometry_mesh(fit_primitive(g) if g.kind == "mesh" else g) for g in desc.geometry.get(name, ())]
    if shapes:
      p, _ = trimesh.sample.sample_surface(trimesh.util.concatenate(shapes), num, seed=i)
      links.append(i)
      pts.append(p)
  return np.array(links), np.stack(pts)


def close_until_contact(hand, T_world_root, scene, *, q0=None, signs=None, steps: int = 200,
                        tolerance: float = 5e-4, link_points=None) -> np.ndarray:
  """(J,) q: each finger closed from q0 (default: rest) until it touches the target's hull.

  link_points: (links (G,), points (G,N,3)) to test, default the hand's feature points (its
  description's shapes); `sim_link_points` gives the simulator's (fatter) fitted primitives."""
  from trojax.sim.closing import closing_signs

  signs = closing_signs(hand) if signs is None else np.asarray(signs)
  q0 = np.asarray(hand.rest if q0 is None else q0, np.float64)
  n, b = _hull_halfspaces(scene)
  limit = np.where(signs > 0, hand.upper, hand.lower)
  f = hand.features
  if link_points is None:
    links, pts = np.asarray(f.link_index)[np.asarray(f.mask)], np.asarray(f.points)[np.asarray(f.mask)]
  else:
    links, pts = (np.asarray(a) for a in link_points)
  moved_by = {hand.source[i]: i for i in range(hand.num_links) if hand.source[i] >= 0
              and hand.multiplier[i] == 1 and hand.offset[i] == 0}
  chain_of_joint = {j: hand.chain_base(moved_by.get(j, 0)) for j in range(hand.num_joints)}
  T_root = jnp.asarray(T_world_root, jnp.float32)
  ts = np.linspace(0.0, 1.0, steps)
  q = q0.copy()
  for chain in sorted({c for j, c in chain_of_joint.items() if signs[j] != 0 and c > 0}):
    joints = np.array([j for j, c in chain_of_joint.items() if c == chain and signs[j] != 0])
    sel = np.array([hand.chain_base(int(l)) == chain for l in links])
    if not sel.any():
      continue
    Q = np.tile(q0, (steps, 1))
    Q[:, joints] += ts[:, None] * (limit[joints] - q0[joints])
    T = np.asarray(_fk(hand)(T_root, jnp.asarray(Q, jnp.float32)), np.float64)[:, links[sel]]  # (S,G',4,4)
    p = np.einsum("sgij,gnj->sgni", T[..., :3, :3], pts[sel]) + T[:, :, None, :3, 3]
    depth = (p.reshape(steps, -1, 3) @ n.T - b).max(-1).min(-1)  # signed distance, < 0 inside
    inside = np.flatnonzero(depth < -tolerance)
    k = steps - 1 if inside.size == 0 else max(int(inside[0]) - 1, 0)
    q[joints] = Q[k, joints]
  return q


def _palm_front(hand) -> float:
  """How far the root link's geometry reaches in front of the palm plane (m, >= 0)."""
  f = hand.features
  rows = [g for g in range(len(f.link_index)) if f.mask[g] and f.link_index[g] == 0]
  if not rows:
    return 0.0
  T_palm_root = np.linalg.inv(hand.T_root_palm)
  z = (np.asarray(f.points[rows[0]]) @ T_palm_root[:3, :3].T + T_palm_root[:3, 3])[:, 2]
  return max(0.0, float(z.max()))


def approach_grasps(hand, scene, num: int, *, seed: int = 0, standoff: float = 0.005,
                    from_above: bool = False, close: bool = True,
                    link_points=None) -> tuple[np.ndarray, np.ndarray]:
  """(num,4,4) wrist poses with the palm facing the target's centre from uniform random
  directions (`from_above`: only from the upper half, as over a table), the palm's geometry
  `standoff` m off its hull, and (num,J) q: fingers closed until contact (`close`), else 30%
  of the way from rest."""
  from trojax.sim.closing import closing_signs

  rng = np.random.default_rng(seed)
  T_obj = scene.T_world_object
  hull = np.asarray(scene.target.mesh.convex_hull.vertices) @ T_obj[:3, :3].T + T_obj[:3, 3]
  centre = T_obj[:3, :3] @ scene.target.com + T_obj[:3, 3]
  d = rng.normal(size=(num, 3))
  if from_above:
    d[:, 2] = -np.abs(d[:, 2]) - 0.5
  d /= np.linalg.norm(d, axis=1, keepdims=True)
  up = rng.normal(size=(num, 3))
  reach = ((hull - centre) @ -d.T).max(0)  # how far the object extends toward the palm
  offset = reach + standoff + _palm_front(hand)
  T = np.stack([palm_pose(hand, centre - offset[k] * d[k], d[k], up[k]) for k in range(num)])
  signs = closing_signs(hand)
  if close:
    q = np.stack([close_until_contact(hand, T[k], scene, signs=signs, link_points=link_points)
                  for k in range(num)])
  else:
    limit = np.where(signs > 0, hand.upper, hand.lower)
    q = np.tile(hand.rest + 0.3 * (limit - hand.rest) * (signs != 0), (num, 1))
  return T, q


def procedural_box_grasp(hand, desc, *, margin: float = 0.012):
  """A box sized to a procedural hand and the wrist pose that wraps it, for tests and demos.

  Returns (box trimesh, T_world_object, T_world_root): the box stands on a table at z = 0 with
  one face flat on the palm, the palm vertical (+x of the palm up, the fingers above), the box
  reaching from `margin` below the palm's lower edge up to just inside the finger bases, and
  thick enough (along the palm normal) that the curling fingers come down onto its far face.
  Close the fingers with `close_until_contact`.
  """
  from trojax.scene.objects import box

  L, W, t = desc.geometry["palm"][0].size
  fingers = sorted({j.name.split("_")[0] for j in desc.joints if j.name.endswith("_j1")})
  r = float(desc.geometry[f"{fingers[0]}_p1"][0].size[0])
  if desc.geometry[f"{fingers[0]}_p1"][0].kind == "box":
    r = float(desc.geometry[f"{fingers[0]}_p1"][0].size[1]) / 2
  proximal = min(desc.joint(f"{f}_j2").origin[0, 3] for f in fingers)
  base_x = desc.joint(f"{fingers[-1]}_abd").origin[0, 3]
  x0, x1 = -L / 2 - margin, base_x - r - 0.002
  top = proximal - t / 2 + 0.004  # just above the second joints when the fingers stand upright
  extents = np.array([x1 - x0, 0.8 * W, top - 0.001])
  # World: palm +x up, palm normal +y, palm +y along world +x; the box's lower face on z = 0.
  R = np.stack([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], axis=1)
  centre_palm = np.array([(x0 + x1) / 2, 0.0, 0.001 + extents[2] / 2])
  T_world_palm = np.eye(4)
  T_world_palm[:3, :3], T_world_palm[:3, 3] = R, [0.0, -centre_palm[2], -x0]
  T_palm_box = np.eye(4)
  T_palm_box[:3, 3] = centre_palm
  return box(extents), T_world_palm @ T_palm_box, T_world_palm @ np.linalg.inv(hand.T_root_palm)


CONTROLS = ("the grasp", "fingers open", "hand 20 cm back", "hand 1.5 cm lower")


def with_controls(hand, T_world_root, q) -> tuple[np.ndarray, np.ndarray]:
  """The grasp and its controls, in the order of CONTROLS -> (T_world_root (4,4,4), q (4,J)): the
  same wrist pose with the fingers at rest; the grasp 20 cm back along the approach axis (no
  contact); the grasp 1.5 cm lower (on procedural_box_grasp, the palm's lower edge 3.5 mm into
  the table). A batch of four: the demo and the protocol tests build the same programs."""
  T_world_root = np.asarray(T_world_root, np.float64)
  away = T_world_root.copy()
  away[:3, 3] -= 0.2 * (T_world_root @ hand.T_root_palm)[:3, 2]
  sunk = T_world_root.copy()
  sunk[2, 3] -= 0.015
  return np.stack([T_world_root, T_world_root, away, sunk]), np.stack([q, hand.rest, q, q])
