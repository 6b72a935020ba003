"""Retargeting predicted link poses to a wrist pose and joint values (supplementary C, REFERENCE §4).

Projected Levenberg–Marquardt over the wrist pose (a right-multiplied SE(3) increment) and the
actuated joints, on link-origin position residuals (plus an optional orientation term), with
joints clipped to their limits after every step and mimic joints solved through their source.
Several seeds run in parallel (vmap); the result is the seed whose forward kinematics has the
lowest mean target-link position error. Seed 0 is deterministic: the wrist from a rigid fit of
the palm and finger-base targets to the rest pose, joints at rest; the others draw joints
uniformly within limits and jitter that wrist.

Single-sample and jit-able with a fixed iteration count; `retarget_batch` vmaps over grasps.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from trojax import se3
from trojax.errors import TrojaxError
from trojax.hand.model import FIXED, PRISMATIC, HandModel, forward_kinematics, link_and_joint_frames


class IKResult(NamedTuple):
  T_world_root: jax.Array  # (4,4)
  q: jax.Array  # (J,)
  position_error: jax.Array  # () mean distance of masked link origins to their targets, metres
  per_seed_error: jax.Array  # (S,) the same for every seed


def _base_weights(hand: HandModel) -> np.ndarray:
  """(L,) 1 for the palm and finger bases (at most one movable joint from the root), else 0.05.

  The rigid fit trusts links that barely move with the fingers; the small weight on the rest keeps
  the fit well posed when fewer than three base links are masked in.
  """
  w = np.full(hand.num_links, 0.05)
  for i in range(hand.num_links):
    depth, j = 0, i
    while j > 0:
      depth += hand.kind[j] != FIXED
      j = hand.parent[j]
    if depth <= 1:
      w[i] = 1.0
  return w


def rigid_fit(src, dst, w):
  """(N,3), (N,3), (N,) -> (4,4) T minimising sum w |T src - dst|^2 (weighted Kabsch)."""
  w = w / jnp.maximum(jnp.sum(w), 1e-12)
  cs, cd = w @ src, w @ dst
  H = ((src - cs[None]) * w[:, None]).T @ (dst - cd[None])
  U, _, Vt = jnp.linalg.svd(H)
  d = jnp.sign(jnp.linalg.det(Vt.T @ U.T))
  D = jnp.diag(jnp.array([1.0, 1.0, 1.0], src.dtype).at[2].set(d))
  R = _rigid(Vt.T @ D @ U.T)
  return se3.make(R, cd - R @ cs)


def _rigid(R):
  """(...,3,3) -> the same rotations made orthonormal (Gram–Schmidt on the first two columns).

  A wrist rotation is a float32 product of an SVD and 20 LM increments; on an H100 an evaluation
  of an early checkpoint returned one that was off by more than 1e-3, which the grasp check
  rightly refuses. Projecting the seed and the result makes every returned pose a rigid transform.
  """
  return se3.matrix_from_6d(se3.matrix_to_6d(R))


def _residual(hand, T_world_root, q, target, mask, orientation_weight: float):
  T = forward_kinematics(hand, T_world_root, q)
  r = (T[:, :3, 3] - target[:, :3, 3]) * mask[:, None]
  if orientation_weight:
    R_err = jnp.einsum("lji,ljk->lik", T[:, :3, :3], target[:, :3, :3])
    rot = jax.vmap(se3.log_so3)(R_err) * mask[:, None] * orientation_weight
    r = jnp.concatenate([r, rot])
  return r.reshape(-1)


def _apply(hand, state, delta):
  """Moves (T_world_root, q) by delta = (dt (3), dw (3), dq (J)) in the wrist's local frame."""
  T, q = state
  dT = se3.make(se3.exp_so3(delta[3:6]), delta[:3])
  q = jnp.clip(q + delta[6:], jnp.asarray(hand.lower, q.dtype), jnp.asarray(hand.upper, q.dtype))
  return T @ dT, q


def _position_jacobian(hand, T_world_root, q, target, mask):
  """Residual (3L,) and its Jacobian (3L, 6+J) in closed form, from one FK pass.

  Columns: the wrist's local translation and rotation increments, then each actuated joint. A
  revolute joint k moves a descendant link origin p at a_k × (p − o_k) (world axis a_k through
  the joint frame origin o_k), a prismatic one at a_k; a mimic joint adds its multiplier times
  that to its source's column. This avoids pushing 6+J tangents through the unrolled FK.
  """
  T, T_joint = link_and_joint_frames(hand, T_world_root, q)
  p, R_root, dtype = T[:, :3, 3], T_world_root[:3, :3], q.dtype
  r = (p - target[:, :3, 3]) * mask[:, None]
  x_root = jnp.einsum("ji,lj->li", R_root, p - T_world_root[None, :3, 3])  # link origins in the root frame
  J_t = jnp.broadcast_to(R_root, (hand.num_links, 3, 3))
  J_w = -jnp.einsum("ij,ljk->lik", R_root, jax.vmap(se3.skew)(x_root))
  a = jnp.einsum("lij,lj->li", T_joint[:, :3, :3], jnp.asarray(hand.axis, dtype))  # (L,3) world axes
  o = T_joint[:, :3, 3]
  revolute = jnp.cross(a[:, None, :], p[None, :, :] - o[:, None, :])  # (K,L,3)
  prismatic = jnp.broadcast_to(a[:, None, :], revolute.shape)
  is_prismatic = np.asarray(hand.kind) == PRISMATIC
  col = jnp.where(is_prismatic[:, None, None], prismatic, revolute)
  S = np.zeros((hand.num_links, hand.num_joints))  # link k's joint value per unit of q[s]
  for k, src in enumerate(hand.source):
    if src >= 0:
      S[k, src] = hand.multiplier[k]
  AS = jnp.asarray(hand.ancestors()[:, :, None] * S[:, None, :], dtype)  # (K,L,J)
  J_q = jnp.einsum("klj,kld->ldj", AS, col)
  J = jnp.concatenate([J_t, J_w, J_q], axis=-1) * mask[:, None, None]
  return r.reshape(-1), J.reshape(-1, 6 + hand.num_joints)


def _spd_solve(A, b, linear_solver: str):
  """A x = b for the damped normal matrix A (symmetric positive definite by construction)."""
  if linear_solver == "cholesky":
    # Half the work of LU and no pivoting: faster on an H100 up to 64 grasps x 8 seeds, slower
    # from 1024 on (docs/BENCHMARKS.md), where XLA's batched LU wins.
    c = jax.lax.linalg.cholesky(A, symmetrize_input=False)
    y = jax.lax.linalg.triangular_solve(c, b[:, None], left_side=True, lower=True)
    return jax.lax.linalg.triangular_solve(c, y, left_side=True, lower=True, transpose_a=True)[:, 0]
  return jnp.linalg.solve(A, b)


LINEAR_SOLVERS = ("lu", "cholesky")


def _solve_one(hand, state, target, mask, iterations: int, orientation_weight: float,
               linear_solver: str = "lu"):
  """Projected LM from one seed; a step is kept only if it lowers the cost (branch-free)."""
  n = 6 + hand.num_joints
  dtype = state[1].dtype

  def linearise(s):
    if not orientation_weight:
      return _position_jacobian(hand, *s, target, mask)
    r = _residual(hand, *s, target, mask, orientation_weight)
    J = jax.jacfwd(lambda d: _residual(hand, *_apply(hand, s, d), target, mask, orientation_weight))(
        jnp.zeros(n, dtype))
    return r, J

  def step(carry, _):
    # The trial point is linearised once: if it is accepted its residual and Jacobian are the
    # next step's, so each iteration costs one FK pass instead of two.
    s, r, J, lam = carry
    JtJ = J.T @ J
    A = JtJ + lam * (jnp.diag(jnp.diag(JtJ)) + 1e-9 * jnp.eye(n, dtype=dtype))
    trial = _apply(hand, s, -_spd_solve(A, J.T @ r, linear_solver))
    r_t, J_t = linearise(trial)
    better = r_t @ r_t < r @ r
    pick = lambda a, b: jax.tree_util.tree_map(lambda x, y: jnp.where(better, x, y), a, b)
    lam = jnp.clip(jnp.where(better, lam / 3.0, lam * 4.0), 1e-7, 1e7)
    return (pick(trial, s), pick(r_t, r), pick(J_t, J), lam), None

  r0, J0 = linearise(state)
  (s, _, _, _), _ = jax.lax.scan(step, (state, r0, J0, jnp.asarray(1e-2, dtype)), None, length=iterations)
  return s


def _seeds(hand, target, mask, key, num_seeds: int):
  dtype = target.dtype
  lower, upper = jnp.asarray(hand.lower, dtype), jnp.asarray(hand.upper, dtype)
  rest = jnp.asarray(hand.rest, dtype)
  T_rest = forward_kinematics(hand, jnp.eye(4, dtype=dtype), rest)
  w = jnp.asarray(_base_weights(hand), dtype) * mask
  T_fit = rigid_fit(T_rest[:, :3, 3], target[:, :3, 3], w)
  # One key per seed (fold_in), so the first k seeds are the same for any num_seeds >= k: more
  # seeds can then never give a worse best error.
  def draw(i):
    kq, kr, kt = jax.random.split(jax.random.fold_in(key, i), 3)
    return (jax.random.uniform(kq, (hand.num_joints,), dtype, lower, upper),
            jax.random.normal(kr, (3,), dtype) * 0.3, jax.random.normal(kt, (3,), dtype) * 0.02)

  q, jitter, shift = jax.vmap(draw)(jnp.arange(num_seeds))
  q, jitter, shift = q.at[0].set(rest), jitter.at[0].set(0.0), shift.at[0].set(0.0)
  T = jax.vmap(lambda w_, t_: se3.make(se3.exp_so3(w_), t_) @ T_fit)(jitter, shift)
  return T, q


def _mean_error(hand, T_world_root, q, target, mask):
  p = forward_kinematics(hand, T_world_root, q)[:, :3, 3]
  d = jnp.linalg.norm(p - target[:, :3, 3], axis=-1)
  return jnp.sum(d * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def check_inputs(hand: HandModel, T_world_link_target, link_mask, num_seeds: int) -> None:
  L = hand.num_links
  if jnp.shape(T_world_link_target) != (L, 4, 4):
    raise TrojaxError(f"T_world_link_target must have shape ({L}, 4, 4) for hand {hand.name!r}, "
                      f"got {jnp.shape(T_world_link_target)}")
  if jnp.shape(link_mask) != (L,):
    raise TrojaxError(f"link_mask must have shape ({L},), got {jnp.shape(link_mask)}")
  if not isinstance(num_seeds, int) or num_seeds < 1:
    raise TrojaxError(f"num_seeds must be a positive int, got {num_seeds!r}")
  if not isinstance(link_mask, jax.core.Tracer) and not np.any(np.asarray(link_mask)):
    raise TrojaxError("link_mask selects no link: nothing to retarget to")
  if not isinstance(T_world_link_target, jax.core.Tracer):
    sel = np.asarray(T_world_link_target)[np.asarray(link_mask, dtype=bool)]
    if not np.all(np.isfinite(sel)):
      raise TrojaxError("T_world_link_target has NaN or infinite values on masked links")


def retarget(hand: HandModel, T_world_link_target, link_mask, *, key, num_seeds: int = 8,
             iterations: int = 20, orientation_weight: float = 0.0,
             linear_solver: str = "lu") -> IKResult:
  """(L,4,4) link targets, (L,) mask -> the best of `num_seeds` projected-LM solves.

  `linear_solver`: how each LM step solves its damped normal equations, "lu" (jnp.linalg.solve,
  the default: faster at batches of 1024+ on an H100) or "cholesky" (faster at small batches);
  the same step up to rounding.
  """
  check_inputs(hand, T_world_link_target, link_mask, num_seeds)
  if linear_solver not in LINEAR_SOLVERS:
    raise TrojaxError(f"linear_solver must be one of {LINEAR_SOLVERS}, got {linear_solver!r}")
  target = jnp.asarray(T_world_link_target)
  dtype = target.dtype if jnp.issubdtype(target.dtype, jnp.floating) else jnp.float32
  target = target.astype(dtype)
  # Unmasked (possibly NaN) targets must not leak into the residual through 0 * NaN.
  mask = jnp.asarray(link_mask).astype(dtype)
  target = jnp.where(mask[:, None, None] > 0, target, jnp.eye(4, dtype=dtype))
  T0, q0 = _seeds(hand, target, mask, key, num_seeds)
  solve = functools.partial(_solve_one, hand, target=target, mask=mask, iterations=iterations,
                            orientation_weight=orientation_weight, linear_solver=linear_solver)
  T, q = jax.vmap(lambda t, qq: solve((t, qq)))(T0, q0)
  T = T.at[:, :3, :3].set(_rigid(T[:, :3, :3]))
  err = jax.vmap(_mean_error, in_axes=(None, 0, 0, None, None))(hand, T, q, target, mask)
  best = jnp.argmin(err)
  return IKResult(T[best], q[best], err[best], err)


def retarget_batch(hand: HandModel, T_world_link_target, link_mask, *, key, num_seeds: int = 8,
                   iterations: int = 20, orientation_weight: float = 0.0,
                   linear_solver: str = "lu") -> IKResult:
  """(B,L,4,4) targets, (L,) or (B,L) mask -> IKResult with a leading batch axis B."""
  T_world_link_target = jnp.asarray(T_world_link_target)
  if T_world_link_target.ndim != 4:
    raise TrojaxError(f"T_world_link_target must have shape (B, {hand.num_links}, 4, 4), "
                      f"got {T_world_link_target.shape}")
  B = T_world_link_target.shape[0]
  link_mask = jnp.asarray(link_mask)
  if link_mask.ndim == 1:
    link_mask = jnp.broadcast_to(link_mask, (B, link_mask.shape[0]))
  check_inputs(hand, T_world_link_target[0], link_mask[0], num_seeds)
  if not isinstance(link_mask, jax.core.Tracer) and not np.all(np.any(np.asarray(link_mask), axis=1)):
    raise TrojaxError("link_mask selects no link for some grasps of the batch")
  if not isinstance(T_world_link_target, jax.core.Tracer):
    sel = np.where(np.asarray(link_mask)[..., None, None], np.asarray(T_world_link_target), 0.0)
    if not np.all(np.isfinite(sel)):
      raise TrojaxError("T_world_link_target has NaN or infinite values on masked links")
  keys = jax.random.split(key, B)
  one = functools.partial(retarget, hand, num_seeds=num_seeds, iterations=iterations,
                          orientation_weight=orientation_weight, linear_solver=linear_solver)
  return jax.vmap(lambda t, m, k: one(t, m, key=k))(T_world_link_target, link_mask, keys)
