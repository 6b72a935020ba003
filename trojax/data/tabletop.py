"""Stage 2 of the grasp data: resting poses on a table and the floating grasps that fit them.

`resting_poses(object_id)` drops the object on a table (plane z = 0) from `num` = 128 random
initial poses in MJX (trojax.sim.settle, the object's exact collision shapes: resting poses
belong to the real shape) and returns the poses it came to rest in. `tabletop_filter` carries
every floating grasp (stage 1: T_object_root, q) into every resting pose, keeping the hand-object
transform, and keeps the rows whose hand and arm proxy do not penetrate the table.

Decisions:
* Initial poses: orientations uniform on SO(3) (normalised Gaussian quaternions), the lowest
  point of the collision shapes `DROP_HEIGHT` = 1-10 cm above the table (uniform), the centre of
  mass above x = y = 0, at rest. Settling: trojax.sim.settle's defaults (0.5-3 s, rest = below
  1 cm/s and 0.2 rad/s over the last 0.25 s).
* Poses that did not come to rest within the budget (a cylinder still rolling, an unstable
  simulation) are dropped, not re-simulated: `resting_poses` returns P <= num poses (raises if
  none rested). Duplicates (the same face down) are kept: they are the drop's distribution, as
  in the paper's 128 samples.
* Each resting pose is then snapped: translated so that its lowest collision point is exactly at
  z = 0 (MuJoCo's soft contact leaves it ~0.01-0.5 mm inside the plane) and its centre of mass
  above x = y = 0; the orientation is the simulator's.
* Penetration (trojax.sim.penetration): exact, on the shapes the clutter check collides (the
  hand's fitted primitives and the arm proxy capsule, radius 3.5 cm, 35 cm behind the palm),
  against the plane z = 0. A row is kept when the deepest point is at most `TOLERANCE` = 1 mm
  below the table: half the check's 2 mm failure threshold (trojax.sim.check.MAX_PEN_ENV),
  leaving room for MJX's float32 and the mm-scale snap, while letting fingertips that touch the
  table (pinches of flat objects) through.
* Yaw: every kept row gets its own random rotation about the vertical through the object frame's
  origin (its centre of mass: trojax's objects are centred on it), object and hand together; a
  plane is yaw-invariant, so the filter is unaffected. `yaw=False` keeps the simulated headings.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from trojax.errors import TrojaxError
from trojax.scene.objects import SceneObject
from trojax.sim.settle import SettleOptions, SettleResult, settler

DROP_HEIGHT = (0.01, 0.10)  # m, lowest point above the table at release
DROP_OPTIONS = SettleOptions(geometry="exact")
TOLERANCE = 0.001  # m, deepest allowed hand/arm point below the table


def _object(obj) -> SceneObject:
  from trojax.data.objects import scene_object

  if isinstance(obj, SceneObject):
    return obj
  if isinstance(obj, str):
    return scene_object(obj)
  raise TrojaxError(f"object_id: expected an object id string or a SceneObject, got {type(obj).__name__}")


def lowest_point(obj: SceneObject, T_world_object) -> np.ndarray:
  """(N,) lowest z of the object's collision shapes at poses (N,4,4); exact for primitives and
  hulls (boxes by corners, spheres and capsules by their radius, hulls by vertices)."""
  from trojax.hand.features import geometry_mesh

  T = np.asarray(T_world_object, np.float64).reshape(-1, 4, 4)
  low = np.full(len(T), np.inf)
  for g in obj.shapes:
    Tg = T @ np.asarray(g.T_link_geom, np.float64)
    if g.kind in ("sphere", "capsule"):
      r = float(g.size[0])
      h = float(g.size[1]) / 2 if g.kind == "capsule" else 0.0
      z = Tg[:, 2, 3] - h * np.abs(Tg[:, 2, 2]) - r
    else:
      v = np.asarray(geometry_mesh(g).vertices, np.float64)  # already in the object frame
      z = (v @ T[:, 2, :3].T + T[:, 2, 3]).min(0)
    low = np.minimum(low, z)
  return low


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
  """(n,3,3) rotations uniform on SO(3) (normalised Gaussian quaternions)."""
  q = rng.normal(size=(n, 4))
  w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
  return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                   np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                   np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def initial_poses(obj, num: int, *, seed: int = 0, height=DROP_HEIGHT) -> np.ndarray:
  """(num,4,4) random release poses above the table (see the module docstring)."""
  obj = _object(obj)
  rng = np.random.default_rng(seed)
  T = np.tile(np.eye(4), (num, 1, 1))
  T[:, :3, :3] = random_rotations(rng, num)
  T[:, :3, 3] = -T[:, :3, :3] @ obj.com  # centre of mass at the origin
  T[:, 2, 3] += rng.uniform(*height, size=num) - lowest_point(obj, T)
  return T


def drop(obj, T_init, *, options: SettleOptions = DROP_OPTIONS) -> SettleResult:
  """Settle the object on the table from poses (N,4,4) -> SettleResult with K = 1 (raw poses)."""
  obj = _object(obj)
  s = settler([obj], "table", options=options)
  return s(np.asarray(T_init, np.float64)[:, None])


def snap(obj, T_world_object) -> np.ndarray:
  """(N,4,4) poses moved so the lowest collision point is at z = 0, the centre of mass above the origin."""
  obj = _object(obj)
  T = np.array(T_world_object, np.float64).reshape(-1, 4, 4)
  com = T[:, :3, :3] @ obj.com + T[:, :3, 3]
  T[:, :2, 3] -= com[:, :2]
  T[:, 2, 3] -= lowest_point(obj, T)
  return T


def resting_poses(object_id, num: int = 128, *, seed: int = 0,
                  options: SettleOptions = DROP_OPTIONS) -> np.ndarray:
  """(P,4,4) T_world_object resting on the table z = 0, P <= num (those that came to rest)."""
  if int(num) < 1:
    raise TrojaxError(f"num: expected a positive number of drops, got {num}")
  obj = _object(object_id)
  res = drop(obj, initial_poses(obj, int(num), seed=seed), options=options)
  keep = res.at_rest[:, 0]
  if not keep.any():
    raise TrojaxError(f"object {obj.name!r}: none of {num} drops came to rest within "
                      f"{options.max_time} s; raise SettleOptions.max_time")
  return snap(obj, res.T_world[keep, 0])


# --------------------------------------------------------------------------- the filter


@dataclasses.dataclass(frozen=True)
class TabletopGrasps:
  """Rows (N,) of grasps carried into resting poses that clear the table."""

  pose_index: np.ndarray  # (N,) into T_world_objects
  grasp_index: np.ndarray  # (N,) into the floating grasps
  T_world_object: np.ndarray  # (N,4,4) the resting pose, after the row's yaw
  T_world_root: np.ndarray  # (N,4,4)
  q: np.ndarray  # (N,J)
  penetration: np.ndarray  # (N,) m, deepest hand/arm point below the table (<= tolerance)

  def __len__(self) -> int:
    return len(self.pose_index)


_FK: dict = {}


def root_frame_links(hand, q) -> np.ndarray:
  """(G,J) -> (G,L,4,4) link poses in the root frame (jit(vmap) FK, cached per hand)."""
  from trojax.hand.model import forward_kinematics

  if id(hand) not in _FK:
    _FK[id(hand)] = (hand, jax.jit(jax.vmap(lambda q: forward_kinematics(hand, jnp.eye(4, dtype=q.dtype), q))))
  qa = jnp.asarray(np.asarray(q, np.float64))
  return np.asarray(_FK[id(hand)][1](qa), np.float64)


def _yaw(psi: np.ndarray) -> np.ndarray:
  c, s = np.cos(psi), np.sin(psi)
  R = np.tile(np.eye(4), (len(psi), 1, 1))
  R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = c, -s, s, c
  return R


def tabletop_filter(hand, T_object_root, q, T_world_objects, *, description=None,
                    tolerance: float = TOLERANCE, yaw: bool = True, seed: int = 0, arm: bool = True,
                    sim_options=None) -> TabletopGrasps:
  """Every floating grasp (T_object_root (G,4,4), q (G,J)) in every resting pose
  (T_world_objects (P,4,4)) whose hand and arm stay within `tolerance` of the table z = 0."""
  from trojax.sim.check import _check_grasps_input, _hand
  from trojax.sim.penetration import hand_shapes, plane_depth

  hand = _hand(hand)
  T_or, qs = _check_grasps_input(hand, T_object_root, q)
  T_wo = np.asarray(T_world_objects, np.float64)
  if T_wo.ndim != 3 or T_wo.shape[1:] != (4, 4) or not np.isfinite(T_wo).all():
    raise TrojaxError(f"T_world_objects: expected finite poses of shape (P, 4, 4), got {T_wo.shape}")
  shapes = hand_shapes(hand, description, sim_options, arm=arm)
  links = root_frame_links(hand, qs)  # (G,L,4,4)
  rows = []
  for p in range(len(T_wo)):
    T_wr = T_wo[p] @ T_or  # (G,4,4)
    depth = plane_depth(shapes, T_wr[:, None] @ links)
    g = np.flatnonzero(depth <= tolerance)
    rows.append((np.full(len(g), p), g, np.maximum(depth[g], 0.0)))
  pi, gi, pen = (np.concatenate(c) for c in zip(*rows)) if rows else (np.zeros(0, int),) * 3
  pi, gi = pi.astype(np.int64), gi.astype(np.int64)
  psi = np.random.default_rng(seed).uniform(0, 2 * np.pi, len(pi)) if yaw else np.zeros(len(pi))
  T_obj = yaw_about_origin(T_wo[pi], psi)
  return TabletopGrasps(pi, gi, T_obj, T_obj @ T_or[gi], qs[gi], pen)


def yaw_about_origin(T_world_object, psi) -> np.ndarray:
  """(N,4,4) poses turned by psi (N,) about the vertical through each object frame's origin
  (the centre of mass for trojax's objects, which are centred on it)."""
  T = np.asarray(T_world_object, np.float64)
  Rz = _yaw(np.asarray(psi, np.float64))
  o = T[:, :3, 3] * np.array([1.0, 1.0, 0.0])
  out = Rz @ T
  out[:, :3, 3] += o - np.einsum("nij,nj->ni", Rz[:, :3, :3], o)
  return out
