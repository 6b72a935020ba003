"""Synthetic geometric pre-training data, until issue 5's dataset exists. NOT simulated grasps.

Every example is built from real components and is a pure function of (data seed, example index):
  * a hand from a pool of procedural hands (`trojax.load_hand('procedural:SEED')`, optionally
    library hands), with its graph-link features;
  * a primitive object (box, sphere, cylinder, capsule or convex blob, largest extent 5-15 cm)
    from a pool of trimesh meshes, randomly rotated, resting on a table (its lowest point at z = 0,
    its mean over x = y = 0); `object_points` are 512 of its surface samples;
  * the table as `env_points`: 2048 points uniform on a 0.6 m square at z = 0;
  * target link poses: forward kinematics (`trojax.forward_kinematics`) of a random joint
    configuration (between the open rest pose and a uniform draw in the limits), with the palm
    frame (`hand.T_root_palm`, +z the approach) facing the object's centre from a random direction
    of the upper hemisphere, its face `stand_off` beyond the object's extreme in that direction.
Nothing checks contact, penetration or stability: the model learns where hands sit around
objects and how their links hang together, which is pre-training, not grasping. `--data DIR` will
read the simulated dataset (issue 5) instead.

Example j of the training stream draws from numpy `default_rng((seed, 0, j))`, the held-out
stream (evaluation: hands procedural:1_000_000 + i, other objects) from `(seed, 1, j)`, so a
batch does not depend on the batch size, the device count or which process makes it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from trojax.data.source import HandLinks
from trojax.errors import TrojaxError
from trojax.hand.library import load_hand
from trojax.hand.model import HandModel

HELD_OUT_HAND_SEED = 1_000_000
TABLE_HALF = 0.3  # m
EXTENT = (0.05, 0.15)  # m, largest bounding-box side of an object
POOL_POINTS = 4  # surface samples per object in the pool, as a multiple of object_points
KINDS = ("box", "sphere", "cylinder", "capsule", "blob")


@dataclasses.dataclass(frozen=True)
class PointScene:
  """What `trojax.sample` needs of a scene: the two clouds (world metres)."""

  object_points: np.ndarray  # (N_o,3)
  env_points: np.ndarray  # (N_e,3)


def primitive(rng: np.random.Generator):
  """A random primitive trimesh, centred, its largest extent uniform in EXTENT."""
  import trimesh

  kind = KINDS[int(rng.integers(len(KINDS)))]
  a = rng.uniform(0.3, 1.0, size=3)
  if kind == "box":
    mesh = trimesh.creation.box(extents=a)
  elif kind == "sphere":
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
  elif kind == "cylinder":
    mesh = trimesh.creation.cylinder(radius=a[0], height=2 * a[1], sections=32)
  elif kind == "capsule":
    mesh = trimesh.creation.capsule(height=2 * a[1], radius=a[0], count=[16, 16])
  else:
    mesh = trimesh.convex.convex_hull(rng.normal(size=(24, 3)) * a)
  mesh.apply_translation(-mesh.bounds.mean(axis=0))
  mesh.apply_scale(rng.uniform(*EXTENT) / float(np.max(mesh.extents)))
  return mesh


def random_rotation(rng: np.random.Generator) -> np.ndarray:
  """Uniform on SO(3) (normalised Gaussian quaternion)."""
  w, x, y, z = (q := rng.normal(size=4)) / np.linalg.norm(q)
  return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                   [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                   [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def palm_pose(rng: np.random.Generator, object_points: np.ndarray, stand_off) -> np.ndarray:
  """T_world_palm: +z toward the object's centre from an upper-hemisphere direction d, the palm
  face `stand_off` (uniform in the range) beyond the object's support in d, random roll."""
  c = object_points.mean(axis=0)
  d = rng.normal(size=3)
  d[2] = abs(d[2])
  d /= np.linalg.norm(d)
  reach = float(np.max((object_points - c) @ d)) + rng.uniform(*stand_off)
  z = -d
  u = rng.normal(size=3)
  x = u - (u @ z) * z
  x /= np.linalg.norm(x)
  T = np.eye(4)
  T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
  T[:3, 3] = c + reach * d
  return T


_HANDS: dict[str, HandLinks] = {}


def _pool_hand(name: str) -> HandLinks:
  """One hand of the pool: its model, float32 link features and a host-side FK (cached)."""
  if name not in _HANDS:
    _HANDS[name] = HandLinks(load_hand(name))
  return _HANDS[name]


class SyntheticSource:
  """The geometric pre-training stream (module docstring); a `trojax.train.data.BatchSource`."""

  def __init__(self, cfg, *, global_batch: int, process_index: int = 0, process_count: int = 1,
               held_out: bool = False):
    if global_batch < 1 or global_batch % process_count:
      raise TrojaxError(f"synthetic source: global batch {global_batch} must be a positive "
                        f"multiple of the process count {process_count}")
    if (cfg.hands < 1 and not cfg.library_hands) or cfg.objects < 1:
      raise TrojaxError("synthetic source: data.hands (or data.library_hands) and data.objects "
                        "must not be empty")
    self.cfg, self.global_batch = cfg, global_batch
    self.rows = global_batch // process_count
    self.first_row = process_index * self.rows
    self.stream = 1 if held_out else 0
    first = HELD_OUT_HAND_SEED if held_out else cfg.hand_seed
    names = [f"procedural:{first + i}" for i in range(cfg.hands)]
    names += [] if held_out else list(cfg.library_hands)
    self.hands = [_pool_hand(n) for n in names]
    rngs = [np.random.default_rng((cfg.seed, self.stream, 7, k)) for k in range(cfg.objects)]
    n = POOL_POINTS * cfg.object_points
    self.objects = [self._surface(primitive(r), n, r) for r in rngs]
    self._next = 0

  @staticmethod
  def _surface(mesh, n: int, rng: np.random.Generator) -> np.ndarray:
    import trimesh

    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2**31)))
    return np.asarray(pts, np.float64)

  def _draw(self, j: int) -> tuple[dict[str, np.ndarray], HandLinks]:
    cfg = self.cfg
    rng = np.random.default_rng((cfg.seed, self.stream, int(j)))
    hand = self.hands[int(rng.integers(len(self.hands)))]
    pool = self.objects[int(rng.integers(len(self.objects)))]
    obj = pool[rng.choice(len(pool), cfg.object_points, replace=False)] @ random_rotation(rng).T
    obj -= np.array([obj[:, 0].mean(), obj[:, 1].mean(), obj[:, 2].min()])
    env = np.concatenate([rng.uniform(-TABLE_HALF, TABLE_HALF, size=(cfg.env_points, 2)),
                          np.zeros((cfg.env_points, 1))], axis=1)
    m = hand.model
    T_world_root = palm_pose(rng, obj, cfg.stand_off) @ np.linalg.inv(m.T_root_palm)
    lo, hi = np.clip(m.lower, -np.pi, np.pi), np.clip(m.upper, -np.pi, np.pi)  # continuous joints
    q = m.rest + rng.uniform() * (rng.uniform(lo, hi) - m.rest)
    ex = {"object_points": obj.astype(np.float32), "env_points": env.astype(np.float32),
          "T_world_link": hand.T_world_link(T_world_root, q), **hand.links}
    return ex, hand

  def example(self, j: int) -> dict[str, np.ndarray]:
    """Example j of this stream, one row of every batch field (trojax.train.data)."""
    return self._draw(j)[0]

  def scene(self, j: int) -> tuple[PointScene, HandModel]:
    """Example j as a scene and its hand, for sampling (the evaluation hook)."""
    ex, hand = self._draw(j)
    return PointScene(ex["object_points"], ex["env_points"]), hand.model

  def next_batch(self) -> dict[str, np.ndarray]:
    start = self._next + self.first_row
    rows = [self.example(j) for j in range(start, start + self.rows)]
    self._next += self.global_batch
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}

  def position(self) -> dict:
    return {"source": "synthetic", "next_example": self._next}

  def restore(self, position: dict) -> None:
    if not isinstance(position, dict) or position.get("source") != "synthetic" or \
        not isinstance(position.get("next_example"), int):
      raise TrojaxError(f"synthetic source: cannot continue from data position {position!r} "
                        f"(written by another source?)")
    self._next = position["next_example"]
