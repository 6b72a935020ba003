"""`trojax.Scene`: the target object, the environment, obstacles, and their point clouds.

The network sees a scene as two point clouds (REFERENCE.md §1): `object_points` (512,3), sampled
from the target's surface, and `env_points` (2048,3), sampled from the environment's surfaces and
the obstacles (shape (0,3) when there is no environment). Both are area-weighted surface samples
in the world frame, reproducible from a seed. The simulator (trojax.sim) needs the geometry
behind them, so a scene made from points alone (`Scene.from_points`) cannot be simulated.

Environments (`EnvSpec`; world z is up, the table top at z = 0, the object near x = y = 0):
  none   nothing but the object (the force protocol's setting).
  table  an infinite plane at z = 0 (MuJoCo plane); its points cover `dims` = (size x, size y),
         default 0.6 x 0.6 m, around the origin.
  box    a bin: floor plane plus four walls; `dims` = (inner x, inner y, wall height, wall
         thickness), default (0.30, 0.30, 0.12, 0.01).
  shelf  one compartment open toward -x: floor plane, back wall (+x), side walls (+-y) and a
         top board; `dims` = (depth x, width y, height z, thickness), default (0.30, 0.40, 0.25, 0.015).
Obstacles are static (welded) objects with their poses; they count as environment in the check.
Clutter scenes (many obstacles, difficulty) are built by the data pipeline on top of `Scene.make`.

`Scene.tabletop` rests the object on the table in its lowest stable pose (among trimesh's
quasi-static stable poses of the hull, the one with the lowest centre of mass), rotated by a
random yaw drawn from the key, its hull's lowest point exactly at z = 0.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from trojax.errors import TrojaxError
from trojax.hand.description import Geometry
from trojax.scene.objects import SceneObject, make_object

NUM_OBJECT_POINTS = 512
NUM_ENV_POINTS = 2048
ENV_KINDS = ("none", "table", "box", "shelf")
_DEFAULT_DIMS = {"none": (), "table": (0.6, 0.6), "box": (0.30, 0.30, 0.12, 0.01),
                 "shelf": (0.30, 0.40, 0.25, 0.015)}
_PLANE_SIZE = 2.0  # m, half-size MuJoCo draws a plane with (collision is infinite)


@dataclasses.dataclass(frozen=True)
class EnvSpec:
  """The static environment: `kind` in ENV_KINDS and its `dims` (see the module docstring)."""

  kind: str = "none"
  dims: tuple[float, ...] = ()

  def __post_init__(self):
    if self.kind not in ENV_KINDS:
      raise TrojaxError(f"env kind: expected one of {ENV_KINDS}, got {self.kind!r}")
    dims = tuple(float(d) for d in (self.dims or _DEFAULT_DIMS[self.kind]))
    if len(dims) != len(_DEFAULT_DIMS[self.kind]) or not all(np.isfinite(d) and d > 0 for d in dims):
      raise TrojaxError(f"env dims for {self.kind!r}: expected {len(_DEFAULT_DIMS[self.kind])} "
                        f"positive numbers, got {self.dims!r}")
    object.__setattr__(self, "dims", dims)

  def shapes(self) -> tuple[tuple[str, Geometry], ...]:
    """(name, Geometry in the world frame) of every static part; planes have kind 'plane' and
    size = the (x, y) extent their points are sampled over."""
    k, d = self.kind, self.dims
    if k == "none":
      return ()
    if k == "table":
      return (("table", Geometry("plane", np.eye(4), np.array([d[0], d[1]]))),)
    if k == "box":
      ix, iy, h, t = d
      floor = Geometry("plane", np.eye(4), np.array([ix + 2 * t, iy + 2 * t]))
      return (("floor", floor),
              ("wall_px", _box((ix / 2 + t / 2, 0, h / 2), (t, iy + 2 * t, h))),
              ("wall_nx", _box((-ix / 2 - t / 2, 0, h / 2), (t, iy + 2 * t, h))),
              ("wall_py", _box((0, iy / 2 + t / 2, h / 2), (ix, t, h))),
              ("wall_ny", _box((0, -iy / 2 - t / 2, h / 2), (ix, t, h))))
    dx, wy, hz, t = d
    return (("floor", Geometry("plane", np.eye(4), np.array([dx, wy + 2 * t]))),
            ("back", _box((dx / 2 + t / 2, 0, hz / 2), (t, wy + 2 * t, hz))),
            ("side_py", _box((0, wy / 2 + t / 2, hz / 2), (dx, t, hz))),
            ("side_ny", _box((0, -wy / 2 - t / 2, hz / 2), (dx, t, hz))),
            ("top", _box((0, 0, hz + t / 2), (dx + t, wy + 2 * t, t))))


def _box(xyz, size) -> Geometry:
  T = np.eye(4)
  T[:3, 3] = xyz
  return Geometry("box", T, np.asarray(size, np.float64))


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
  """A grasping scene. Arrays are pytree leaves; the host geometry is static (hashed by identity).

  object_points (512,3), env_points (2048,3) or (0,3), world frame. T_world_object (4,4) or None
  for a points-only scene; T_world_obstacles (K,4,4) for `obstacles` (K,).
  """

  object_points: np.ndarray
  env_points: np.ndarray
  T_world_object: np.ndarray | None = None
  T_world_obstacles: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 4, 4)))
  target: SceneObject | None = None
  env: EnvSpec = EnvSpec()
  obstacles: tuple[SceneObject, ...] = ()

  @property
  def simulatable(self) -> bool:
    return self.target is not None

  def require_geometry(self, what: str) -> None:
    """Raise unless the scene has the geometry `what` (e.g. 'simulation') needs."""
    if not self.simulatable:
      raise TrojaxError(f"scene: made from points only (Scene.from_points); {what} needs the "
                        f"object's geometry: build it with Scene.single, Scene.tabletop or Scene.make")

  # ------------------------------------------------------------------ constructors

  @staticmethod
  def from_points(object_points, env_points=None) -> "Scene":
    """A points-only scene for sampling grasps; (N,3) object and (M,3) env points, world frame."""
    obj = _points("object_points", object_points, allow_empty=False)
    env = _points("env_points", np.zeros((0, 3)) if env_points is None else env_points, allow_empty=True)
    return Scene(obj, env)

  @staticmethod
  def make(target, T_world_object=None, *, env: EnvSpec | str = "none", obstacles=(),
           seed: int = 0, decomposition: str = "hull") -> "Scene":
    """The general constructor: target (trimesh or SceneObject) at T_world_object (identity by
    default), an environment, and static obstacles as (mesh or SceneObject, T_world_obstacle)."""
    target = _object(target, "target", decomposition)
    T = np.eye(4) if T_world_object is None else _pose("T_world_object", T_world_object)
    env = EnvSpec(env) if isinstance(env, str) else env
    if not isinstance(env, EnvSpec):
      raise TrojaxError(f"env: expected an EnvSpec or a kind name, got {type(env).__name__}")
    obs = tuple(_object(o, f"obstacles[{i}]", decomposition) for i, (o, _) in enumerate(obstacles))
    T_obs = np.stack([_pose(f"obstacles[{i}] pose", T) for i, (_, T) in enumerate(obstacles)]) \
        if obstacles else np.zeros((0, 4, 4))
    obj_pts = _sample([(target.mesh, T)], NUM_OBJECT_POINTS, seed)
    env_parts = _env_meshes(env) + [(o.mesh, To) for o, To in zip(obs, T_obs)]
    env_pts = _sample(env_parts, NUM_ENV_POINTS, seed + 1) if env_parts else np.zeros((0, 3))
    return Scene(obj_pts, env_pts, T, T_obs, target, env, obs)

  @staticmethod
  def single(object_mesh, T_world_object=None, *, seed: int = 0,
             decomposition: str = "hull") -> "Scene":
    """One free object and no environment (the force protocol's scene)."""
    return Scene.make(object_mesh, T_world_object, env="none", seed=seed, decomposition=decomposition)

  @staticmethod
  def tabletop(object_mesh, *, key, table=(0.6, 0.6), decomposition: str = "hull") -> "Scene":
    """The object resting on a table (top at z = 0) in its lowest stable pose, random yaw."""
    target = _object(object_mesh, "object_mesh", decomposition)
    u = np.asarray(jax.random.uniform(key, (2,)), np.float64)
    T = resting_pose(target, yaw=2 * np.pi * u[0])
    return Scene.make(target, T, env=EnvSpec("table", tuple(table)), seed=int(u[1] * 2**31))


def resting_pose(obj: SceneObject, *, yaw: float = 0.0) -> np.ndarray:
  """T_world_object resting on z = 0 (hull's lowest point), centre of mass above x = y = 0."""
  hull = obj.mesh.convex_hull
  poses, probs = hull.compute_stable_poses(center_mass=obj.com)
  if len(poses) == 0:
    poses = np.eye(4)[None]
  heights = [(T[:3, :3] @ obj.com + T[:3, 3])[2] - (hull.vertices @ T[:3, :3].T + T[:3, 3])[:, 2].min()
             for T in poses]
  T = np.asarray(poses[int(np.argmin(heights))], np.float64)
  c, s = np.cos(yaw), np.sin(yaw)
  Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
  T = np.block([[Rz @ T[:3, :3], (Rz @ T[:3, 3])[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
  lowest = (hull.vertices @ T[:3, :3].T + T[:3, 3])[:, 2].min()
  com = T[:3, :3] @ obj.com + T[:3, 3]
  T[:3, 3] -= np.array([com[0], com[1], lowest])
  return T


jax.tree_util.register_dataclass(
    Scene, data_fields=["object_points", "env_points", "T_world_object", "T_world_obstacles"],
    meta_fields=["target", "env", "obstacles"])


# --------------------------------------------------------------------------- helpers


def _object(x, name: str, decomposition: str) -> SceneObject:
  return x if isinstance(x, SceneObject) else make_object(x, name=name, decomposition=decomposition)


def _points(name: str, x, *, allow_empty: bool) -> np.ndarray:
  a = np.asarray(x, dtype=np.float64)
  if a.ndim != 2 or a.shape[1] != 3 or (not allow_empty and a.shape[0] == 0):
    raise TrojaxError(f"{name}: expected shape (N, 3){'' if allow_empty else ' with N > 0'}, got {a.shape}")
  if not np.all(np.isfinite(a)):
    raise TrojaxError(f"{name}: contains NaN or infinite values")
  return a


def _pose(name: str, T) -> np.ndarray:
  T = np.asarray(T, dtype=np.float64)
  if T.shape != (4, 4) or not np.all(np.isfinite(T)):
    raise TrojaxError(f"{name}: expected a finite (4, 4) transform, got shape {T.shape}")
  if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-5) or np.linalg.det(T[:3, :3]) < 0 \
      or not np.allclose(T[3], [0, 0, 0, 1]):
    raise TrojaxError(f"{name}: not a rigid transform (rotation part must be orthonormal, det +1)")
  return T


def _env_meshes(env: EnvSpec) -> list:
  """(trimesh, T_world) per environment part; planes become their sampled rectangle."""
  import trimesh

  out = []
  for _, g in env.shapes():
    if g.kind == "plane":
      sx, sy = g.size
      m = trimesh.Trimesh([[-sx / 2, -sy / 2, 0], [sx / 2, -sy / 2, 0], [sx / 2, sy / 2, 0],
                           [-sx / 2, sy / 2, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    else:
      m = trimesh.creation.box(extents=g.size)
    out.append((m, g.T_link_geom))
  return out


def _sample(parts, num: int, seed: int) -> np.ndarray:
  """(num,3) area-weighted samples over the union of (mesh, T_world_mesh) parts."""
  import trimesh

  placed = []
  for m, T in parts:
    m = m.copy()
    m.apply_transform(T)
    placed.append(m)
  union = trimesh.util.concatenate(placed) if len(placed) > 1 else placed[0]
  pts, _ = trimesh.sample.sample_surface(union, num, seed=seed)
  return np.asarray(pts, np.float64)
