"""Retargeting: exact targets are recovered, noisy ones match a float64 scipy reference."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from scipy.spatial.transform import Rotation

import trojax
from trojax import ik
from trojax.hand.library import load_description
from trojax.hand.model import batch_forward_kinematics as batch_fk, build_hand, forward_kinematics

from hands import ALL, DISTINCT, PROCEDURAL, random_configs

B = 256


def hand_of(name):
  desc, rest, T_root_palm = load_description(name)
  return build_hand(desc, rest=rest, T_root_palm=T_root_palm)


def targets(hand, n, seed, dtype=jnp.float32):
  T, q = random_configs(hand, n, seed, dtype)
  return batch_fk(hand, T, q)


@pytest.mark.parametrize("name", DISTINCT)
def test_recovers_exact_targets(name):
  hand = hand_of(name)
  tgt = targets(hand, B, seed=0)
  mask = jnp.ones(hand.num_links, bool)
  res = jax.jit(lambda t, k: ik.retarget_batch(hand, t, mask, key=k))(tgt, jax.random.key(0))
  err = np.asarray(res.position_error)
  assert (err < 1e-3).mean() >= 0.99, f"{name}: {np.sort(err)[-5:]}"
  q = np.asarray(res.q)
  assert np.all(q >= hand.lower - 1e-6) and np.all(q <= hand.upper + 1e-6)
  # The reported error is the FK error of the returned solution (independent recomputation).
  fk = batch_fk(hand, res.T_world_root, res.q)
  recomputed = np.linalg.norm(np.asarray(fk[:, :, :3, 3] - tgt[:, :, :3, 3]), axis=-1).mean(-1)
  np.testing.assert_allclose(recomputed, err, atol=1e-6)


def test_returned_wrist_poses_are_rigid_even_for_wild_targets():
  """Targets that are no link poses at all (random 3x4 blocks, up to 1e9 m) still give wrist
  poses the grasp check accepts: orthonormal rotations with det +1."""
  hand = hand_of("allegro")
  rng = np.random.default_rng(3)
  f = jax.jit(lambda t, k: ik.retarget_batch(hand, t, jnp.ones(hand.num_links, bool), key=k))
  for scale in (1e-6, 1.0, 1e3, 1e9):
    tgt = np.tile(np.eye(4, dtype=np.float32), (16, hand.num_links, 1, 1))
    tgt[..., :3, :] = rng.normal(size=(16, hand.num_links, 3, 4)) * scale
    R = np.asarray(f(jnp.asarray(tgt), jax.random.key(0)).T_world_root[:, :3, :3], np.float64)
    assert np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max() < 1e-5, scale
    assert np.all(np.linalg.det(R) > 0), scale


def test_projection_to_rotations():
  """ik._rigid leaves a rotation as it is and makes a perturbed one orthonormal, close by."""
  R = Rotation.random(32, random_state=4).as_matrix().astype(np.float32)
  np.testing.assert_allclose(np.asarray(ik._rigid(jnp.asarray(R))), R, atol=1e-6)
  noisy = R + np.random.default_rng(4).normal(scale=1e-2, size=R.shape).astype(np.float32)
  P = np.asarray(ik._rigid(jnp.asarray(noisy)), np.float64)
  assert np.abs(P @ np.swapaxes(P, 1, 2) - np.eye(3)).max() < 1e-5
  assert np.all(np.linalg.det(P) > 0) and np.abs(P - R).max() < 0.1


class ScipyReference:
  """float64 bounded least squares over (rotvec, t, q) from several starts (scipy's TRF)."""

  def __init__(self, hand):
    self.hand = hand

    def positions(x):
      T = trojax.se3.make(trojax.se3.exp_so3(x[:3]), x[3:6])
      return forward_kinematics(hand, T, x[6:])[:, :3, 3].reshape(-1)

    # Compiled once per hand (float64: x64 is on in the tests); the exact Jacobian spares scipy
    # its finite differences.
    self.positions = jax.jit(positions)
    self.jacobian = jax.jit(jax.jacfwd(positions))
    self.lo = np.concatenate([np.full(6, -np.inf), hand.lower])
    self.hi = np.concatenate([np.full(6, np.inf), hand.upper])

  def best_error(self, target, starts) -> float:
    p = np.asarray(target[:, :3, 3], np.float64).reshape(-1)
    best = np.inf
    for x0 in starts:
      sol = scipy.optimize.least_squares(
          lambda x: np.asarray(self.positions(jnp.asarray(x))) - p, np.clip(x0, self.lo, self.hi),
          jac=lambda x: np.asarray(self.jacobian(jnp.asarray(x))), bounds=(self.lo, self.hi),
          method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
      best = min(best, float(np.linalg.norm(sol.fun.reshape(-1, 3), axis=1).mean()))
    return best


@pytest.mark.parametrize("name", PROCEDURAL[:3] + [ALL[-1]])
def test_noisy_targets_match_float64_reference(name):
  hand = hand_of(name)
  rng = np.random.default_rng(5)
  T, q = random_configs(hand, 6, seed=7)
  clean = batch_fk(hand, T, q)
  noisy = np.asarray(clean).copy()
  noisy[:, :, :3, 3] += rng.normal(scale=0.005, size=noisy[:, :, :3, 3].shape)
  mask = jnp.ones(hand.num_links, bool)
  solve = jax.jit(lambda t, k: ik.retarget_batch(hand, t, mask, key=k))
  res = solve(jnp.asarray(noisy, jnp.float32), jax.random.key(1))
  reference = ScipyReference(hand)
  for b in range(6):
    starts = [np.concatenate([Rotation.from_matrix(np.asarray(T[b, :3, :3])).as_rotvec(),
                              np.asarray(T[b, :3, 3]), np.asarray(q[b])])]
    for k in range(7):
      qk = rng.uniform(hand.lower, hand.upper)
      starts.append(np.concatenate([starts[0][:3] + rng.normal(scale=0.3, size=3), starts[0][3:6], qk]))
    ref = reference.best_error(noisy[b], starts)
    assert float(res.position_error[b]) <= 1.10 * ref + 1e-5, (b, float(res.position_error[b]), ref)


def test_more_seeds_never_worse_and_one_seed_works():
  hand = hand_of("procedural:4")
  tgt = targets(hand, 32, seed=3)
  tgt = tgt.at[:, :, :3, 3].add(0.004)  # offset: the optimum is not exact, so seeds matter
  mask = jnp.ones(hand.num_links, bool)
  errs = {}
  for s in (1, 2, 8, 16):
    res = jax.jit(lambda t, k: ik.retarget_batch(hand, t, mask, key=k, num_seeds=s))(tgt, jax.random.key(9))
    errs[s] = np.asarray(res.position_error)
    assert res.per_seed_error.shape == (32, s)
  for a, b in ((1, 2), (2, 8), (8, 16)):
    assert np.all(errs[b] <= errs[a] + 1e-7)


def test_cholesky_step_matches_lu_and_a_float64_solve():
  rng = np.random.default_rng(0)
  for n in (7, 28):
    J = rng.normal(size=(3 * n, n))
    A = J.T @ J + 1e-2 * np.diag(np.diag(J.T @ J))
    b = rng.normal(size=n)
    x64 = np.linalg.solve(A, b)
    for solver in ik.LINEAR_SOLVERS:
      x = np.asarray(ik._spd_solve(jnp.asarray(A, jnp.float32), jnp.asarray(b, jnp.float32), solver))
      np.testing.assert_allclose(x, x64, rtol=2e-3, atol=2e-4 * np.abs(x64).max())
  hand = hand_of("procedural:3")
  tgt = targets(hand, 16, seed=5)
  mask = jnp.ones(hand.num_links, bool)
  res = {s: jax.jit(lambda t, k: ik.retarget_batch(hand, t, mask, key=k, linear_solver=s))(tgt, jax.random.key(2))
         for s in ik.LINEAR_SOLVERS}
  for r in res.values():
    assert np.all(np.asarray(r.position_error) < 1e-3)
  with pytest.raises(trojax.TrojaxError, match="linear_solver"):
    ik.retarget(hand, tgt[0], mask, key=jax.random.key(0), linear_solver="qr")


def test_mask_restricts_the_fit():
  hand = hand_of("procedural:5")
  tgt = np.asarray(targets(hand, 4, seed=1)).copy()
  mask = np.zeros(hand.num_links, bool)
  mask[: hand.num_links // 2] = True
  tgt[:, ~mask] = np.nan  # unmasked targets are never read
  res = jax.jit(lambda t, k: ik.retarget_batch(hand, t, jnp.asarray(mask), key=k))(jnp.asarray(tgt), jax.random.key(0))
  assert np.all(np.isfinite(np.asarray(res.q))) and np.all(np.asarray(res.position_error) < 1e-3)


def test_bad_inputs_raise():
  hand = hand_of("procedural:1")
  L = hand.num_links
  good = targets(hand, 1, seed=0)[0]
  key = jax.random.key(0)
  with pytest.raises(trojax.TrojaxError, match="shape"):
    ik.retarget(hand, good[:-1], jnp.ones(L - 1, bool), key=key)
  with pytest.raises(trojax.TrojaxError, match="link_mask must have shape"):
    ik.retarget(hand, good, jnp.ones(L + 1, bool), key=key)
  with pytest.raises(trojax.TrojaxError, match="no link"):
    ik.retarget(hand, good, jnp.zeros(L, bool), key=key)
  with pytest.raises(trojax.TrojaxError, match="NaN"):
    ik.retarget(hand, good.at[0, 0, 3].set(jnp.nan), jnp.ones(L, bool), key=key)
  with pytest.raises(trojax.TrojaxError, match="num_seeds"):
    ik.retarget(hand, good, jnp.ones(L, bool), key=key, num_seeds=0)
  with pytest.raises(trojax.TrojaxError, match="NaN"):
    ik.retarget_batch(hand, jnp.stack([good, good.at[1, 1, 3].set(jnp.nan)]), jnp.ones(L, bool), key=key)


def test_checks_accept_concrete_arrays_closed_over_by_jit():
  """A mask or joint vector captured by a jitted closure is concrete, but jnp ops on it are traced
  inside jit: the value checks must run on the host (numpy) or they raise TracerBoolConversionError."""
  hand = hand_of("procedural:1")
  tgt = targets(hand, 1, seed=2)[0]
  mask = jnp.ones(hand.num_links, bool)
  eager = ik.retarget(hand, tgt, mask, key=jax.random.key(0), num_seeds=2, iterations=5)
  jitted = jax.jit(lambda t: ik.retarget(hand, t, mask, key=jax.random.key(0), num_seeds=2,
                                         iterations=5))(tgt)
  np.testing.assert_allclose(np.asarray(jitted.q), np.asarray(eager.q), atol=1e-5)
  q = jnp.asarray(hand.rest)
  fk = jax.jit(lambda T: forward_kinematics(hand, T, q))(jnp.eye(4))
  np.testing.assert_allclose(np.asarray(fk), np.asarray(forward_kinematics(hand, jnp.eye(4), q)),
                             atol=1e-6)
