"""Grasp diversity over the successful grasps of a set (REFERENCE.md §5).

* T(R,O): the mean, over degrees of freedom, of the standard deviation of successful grasps'
  joint vectors, the wrist included. The predecessors' hands carry six virtual root joints
  (three prismatic, three revolute); trojax's wrist is an SE(3) pose, so its six values are the
  root translation (m) and rotation vector (rad, log of the rotation), next to q (rad or m).
* DexGraspBench: the cumulative explained variance of the first 5 principal components of the
  same vectors (centred, not scaled). Higher means the grasps vary along fewer directions, so
  lower is more diverse; fewer than 6 successful grasps give 1.0 (at most 5 directions exist).
"""

from __future__ import annotations

import numpy as np

from trojax.errors import TrojaxError


def grasp_vectors(T_world_root, q) -> np.ndarray:
  """(G,4,4), (G,J) -> (G, 6 + J): root translation, root rotation vector, q."""
  from scipy.spatial.transform import Rotation

  T, q = np.asarray(T_world_root, np.float64), np.asarray(q, np.float64)
  if T.ndim != 3 or T.shape[1:] != (4, 4) or q.ndim != 2 or q.shape[0] != T.shape[0]:
    raise TrojaxError(f"T_world_root (G,4,4) and q (G,J) must match, got {T.shape} and {q.shape}")
  rotvec = Rotation.from_matrix(T[:, :3, :3]).as_rotvec() if len(T) else np.zeros((0, 3))
  return np.concatenate([T[:, :3, 3], rotvec, q], axis=1)


def _successful(T_world_root, q, success) -> np.ndarray:
  x = grasp_vectors(T_world_root, q)
  if success is None:
    return x
  s = np.asarray(success, bool)
  if s.shape != (x.shape[0],):
    raise TrojaxError(f"success: expected shape ({x.shape[0]},), got {s.shape}")
  return x[s]


def diversity_std(T_world_root, q, success=None) -> float:
  """T(R,O)'s diversity: mean over the 6 + J dimensions of the std of successful grasps
  (NaN with fewer than 2)."""
  x = _successful(T_world_root, q, success)
  return float(np.mean(np.std(x, axis=0))) if len(x) >= 2 else float("nan")


def diversity_pca(T_world_root, q, success=None, *, components: int = 5) -> float:
  """DexGraspBench's diversity: cumulative explained variance of the first 5 PCs (lower is more
  diverse); NaN with fewer than 2 successful grasps."""
  x = _successful(T_world_root, q, success)
  if len(x) < 2:
    return float("nan")
  x = x - x.mean(0)
  var = np.linalg.svd(x, compute_uv=False) ** 2
  total = var.sum()
  return 1.0 if total <= 0 else float(min(1.0, var[:components].sum() / total))
