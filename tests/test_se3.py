"""trojax.se3.matrix_to_quat against MuJoCo's mju_mat2Quat and through quat_to_matrix."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from trojax import se3


def test_matrix_to_quat_matches_mujoco_and_round_trips():
  rng = np.random.default_rng(0)
  R = Rotation.random(200, random_state=1).as_matrix()
  # Near 180 degrees about each axis and an arbitrary one: the trace is ~ -1, where the w case
  # is ill-conditioned and another of Shepperd's cases must be picked.
  axes = np.concatenate([np.eye(3), rng.normal(size=(3, 3))])
  axes /= np.linalg.norm(axes, axis=1, keepdims=True)
  R = np.concatenate([R, Rotation.from_rotvec(axes * (np.pi - 1e-4)).as_matrix(), np.eye(3)[None]])
  q = np.asarray(jax.jit(jax.vmap(se3.matrix_to_quat))(jnp.asarray(R)))
  assert np.all(q[:, 0] >= 0)
  for Ri, qi in zip(R, q):
    ref = np.zeros(4)
    mujoco.mju_mat2Quat(ref, np.ascontiguousarray(Ri).reshape(9))
    ref *= np.sign(ref[0]) if ref[0] != 0 else 1.0
    assert min(np.abs(qi - ref).max(), np.abs(qi + ref).max()) < 1e-6
  back = np.asarray(jax.vmap(se3.quat_to_matrix)(jnp.asarray(q)))
  np.testing.assert_allclose(back, R, atol=1e-6)
