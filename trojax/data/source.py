"""The dataset as a training stream: `DatasetSource`, a trojax.train.data.BatchSource.

Order: the stream runs through the view in epochs; epoch e is the permutation
`numpy.random.default_rng((seed, e)).permutation(N)`, and example j of the stream is row
perm_{j // N}[j % N]. So example j is a pure function of (dataset, seed, j): a batch does not
depend on the batch size, the process count or which process makes it. Global batch b holds
examples [b * B, (b + 1) * B); process p takes its contiguous B / P rows. The position is the
example counter (plus the seed and the view's fingerprint, so a checkpoint cannot continue on
another dataset by mistake).

Each example (trojax.train.data.FIELDS):
  object_points (512,3), env_points (2048,3) float32   the rebuilt clouds (Dataset.clouds)
  T_world_link (25,4,4) float32   forward kinematics of the stored (T_world_root, q), taken at
                                  the hand's graph links (features.link_index), identity where
                                  masked: FK runs in the root frame (float32, a CPU-jitted
                                  single-sample function per hand, so every example is computed
                                  by the same program) and T_world_root is applied in float64,
                                  as trojax.train.synthetic does
  bps, centroid, radius, pos, kin (float32), mask (bool)   the hand's graph-link features

The link poses of the first `LINK_CACHE_ROWS` rows a source meets are kept: the per-example FK
call (~90 us of jax dispatch on the CPU) was most of a batch's cost, and a small dataset is
revisited every epoch. The cached value is the very array the FK made, so nothing changes but time.
"""

from __future__ import annotations

import contextlib
import functools

import jax
import numpy as np

from trojax.data import schema
from trojax.errors import TrojaxError
from trojax.hand.model import forward_kinematics
from trojax.scene.scene import NUM_ENV_POINTS, NUM_OBJECT_POINTS

_EYE = np.eye(4, dtype=np.float32)
LINK_CACHE_ROWS = 1 << 16  # (25,4,4) float32 per row: ~100 MB at most


@functools.lru_cache(maxsize=1)
def _host_device():
  try:
    return jax.local_devices(backend="cpu")[0]
  except RuntimeError:  # JAX_PLATFORMS without cpu
    return None


def _on_host():
  """Per-example FK stays on the CPU, off the accelerator's stream, when it can."""
  device = _host_device()
  return contextlib.nullcontext() if device is None else jax.default_device(device)


class HandLinks:
  """One hand's float32 graph-link features and its root-frame FK."""

  def __init__(self, hand):
    f = hand.features
    self.model = hand
    self.links = {k: np.asarray(getattr(f, k), np.float32)
                  for k in ("bps", "centroid", "radius", "pos", "kin")}
    self.links["mask"] = np.asarray(f.mask, bool)
    self.link_index = np.asarray(f.link_index)
    self._fk = jax.jit(lambda T, q: forward_kinematics(hand, T, q))

  def T_root_link(self, q: np.ndarray) -> np.ndarray:
    """(J,) -> (L,4,4) float64 link poses in the root frame (float32 FK on the host CPU)."""
    with _on_host():
      return np.asarray(self._fk(_EYE, np.asarray(q, np.float32)), np.float64)

  def T_world_link(self, T_world_root: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(4,4), (J,) -> (G,4,4) float32 graph-link poses, identity on padding."""
    T = (np.asarray(T_world_root, np.float64)[None] @ self.T_root_link(q))[self.link_index]
    return np.where(self.links["mask"][:, None, None], T, np.eye(4)).astype(np.float32)


@functools.lru_cache(maxsize=64)
def hand_links(hand: str, hand_params: str = "") -> HandLinks:
  return HandLinks(schema.hand_model(hand, hand_params))


class DatasetSource:
  """A Dataset view as a BatchSource (module docstring)."""

  def __init__(self, dataset, *, global_batch: int, process_index: int = 0, process_count: int = 1,
               seed: int = 0):
    if process_count < 1 or not 0 <= process_index < process_count:
      raise TrojaxError(f"dataset source: process_index {process_index} must be in [0, {process_count})")
    if global_batch < 1 or global_batch % process_count:
      raise TrojaxError(f"dataset source: global batch {global_batch} must be a positive multiple "
                        f"of the process count {process_count}")
    if len(dataset) == 0:
      raise TrojaxError(f"dataset source: the dataset ({', '.join(dataset.shards) or 'no shards'}) "
                        f"has no annotations to train on")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
      raise TrojaxError(f"dataset source: seed must be a non-negative int, got {seed!r}")
    self.dataset, self.seed, self.global_batch = dataset, int(seed), global_batch
    self.rows = global_batch // process_count
    self.first_row = process_index * self.rows
    self.fingerprint = dataset.fingerprint()
    self._perm = (-1, None)
    self._next = 0
    self._links: dict[int, np.ndarray] = {}  # row -> T_world_link (module docstring)

  def row(self, j: int) -> int:
    """The view's row that is example j of the stream."""
    n = len(self.dataset)
    epoch, k = divmod(int(j), n)
    if self._perm[0] != epoch:
      self._perm = (epoch, np.random.default_rng((self.seed, epoch)).permutation(n))
    return int(self._perm[1][k])

  def example(self, j: int) -> dict[str, np.ndarray]:
    """Example j of the stream: one row of every batch field."""
    i = self.row(j)
    a = self.dataset[i]
    hand = hand_links(a.hand, a.hand_params)
    obj, env = self.dataset.clouds(i)
    if obj.shape != (NUM_OBJECT_POINTS, 3) or env.shape != (NUM_ENV_POINTS, 3):
      raise TrojaxError(f"{a.shard}: row {a.row}: rebuilt clouds have shapes {obj.shape}, "
                        f"{env.shape}; training needs ({NUM_OBJECT_POINTS}, 3), ({NUM_ENV_POINTS}, 3)")
    return {"object_points": obj, "env_points": env, "T_world_link": self._link_poses(i, a, hand),
            **hand.links}

  def _link_poses(self, i: int, a, hand: HandLinks) -> np.ndarray:
    T = self._links.get(i)
    if T is None:
      T = hand.T_world_link(a.T_world_root, a.q)
      if len(self._links) < LINK_CACHE_ROWS:
        self._links[i] = T
    return T

  def next_batch(self) -> dict[str, np.ndarray]:
    start = self._next + self.first_row
    rows = [self.example(j) for j in range(start, start + self.rows)]
    self._next += self.global_batch
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}

  def position(self) -> dict:
    return {"source": "dataset", "next_example": self._next, "seed": self.seed,
            "fingerprint": self.fingerprint}

  def restore(self, position: dict) -> None:
    if not isinstance(position, dict) or position.get("source") != "dataset" or \
        not isinstance(position.get("next_example"), int):
      raise TrojaxError(f"dataset source: cannot continue from data position {position!r} "
                        f"(written by another source?)")
    if position.get("seed") != self.seed or position.get("fingerprint") != self.fingerprint:
      raise TrojaxError("dataset source: the position was written for another dataset or seed "
                        f"(seed {position.get('seed')!r}, fingerprint {position.get('fingerprint')!r}; "
                        f"this source: seed {self.seed}, fingerprint {self.fingerprint})")
    self._next = position["next_example"]
