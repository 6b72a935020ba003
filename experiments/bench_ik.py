"""Retargeting speed: trojax's batched multi-seed IK against a float64 scipy reference.

  python experiments/bench_ik.py [--hands allegro shadow] [--batches 1 64 1024 4096] [--scipy]

Milliseconds per call of `retarget_batch` (B grasps x 8 seeds, `--iterations` LM iterations, 20
by default, float32, jit) on the default jax device, and the accuracy reached: the median position
error on exact targets, and on targets with 5 mm of Gaussian noise (what fewer iterations cost).
`--scipy` also times scipy.optimize.least_squares (TRF, float64, exact Jacobian from jax, one start
per grasp) per grasp on the CPU and reports it scaled to the batch. Target on one H100: 1024 x 8
in under 15 ms.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402

import trojax  # noqa: E402
from trojax import ik  # noqa: E402


def targets(hand, n: int, seed: int = 0):
  rng = np.random.default_rng(seed)
  q = rng.uniform(hand.lower, hand.upper, size=(n, hand.num_joints)).astype(np.float32)
  R = jax.vmap(trojax.se3.exp_so3)(jnp.asarray(rng.normal(size=(n, 3)), jnp.float32))
  T = jnp.tile(jnp.eye(4), (n, 1, 1)).at[:, :3, :3].set(R).at[:, :3, 3].set(
      jnp.asarray(rng.normal(scale=0.3, size=(n, 3)), jnp.float32))
  return jax.vmap(trojax.forward_kinematics, in_axes=(None, 0, 0))(hand, T, jnp.asarray(q))


def trojax_ms(hand, batch: int, seeds: int, iterations: int, solver: str):
  tgt = targets(hand, batch)
  mask = jnp.ones(hand.num_links, bool)
  f = jax.jit(lambda t, k: ik.retarget_batch(hand, t, mask, key=k, num_seeds=seeds,
                                                  iterations=iterations, linear_solver=solver))
  t0 = time.perf_counter()
  res = f(tgt, jax.random.key(0))
  res.q.block_until_ready()
  compile_s = time.perf_counter() - t0
  ms = 1e3 * benchlib.median_seconds(lambda: f(tgt, jax.random.key(1)).q.block_until_ready(), repeats=5)
  noise = jax.random.normal(jax.random.key(2), tgt[..., :3, 3].shape, tgt.dtype) * 0.005
  noisy = f(tgt.at[..., :3, 3].add(noise), jax.random.key(3)).position_error
  return ms, compile_s, float(np.median(np.asarray(res.position_error))), float(np.median(np.asarray(noisy)))


def scipy_ms_per_grasp(hand, n: int = 8) -> float:
  import scipy.optimize
  with jax.default_device(jax.devices("cpu")[0]):
    jax.config.update("jax_enable_x64", True)

    def positions(x):
      T = trojax.se3.make(trojax.se3.exp_so3(x[:3]), x[3:6])
      return trojax.forward_kinematics(hand, T, x[6:])[:, :3, 3].reshape(-1)

    pos, jac = jax.jit(positions), jax.jit(jax.jacfwd(positions))
    tgt = np.asarray(targets(hand, n), np.float64)
    lo = np.concatenate([np.full(6, -np.inf), hand.lower])
    hi = np.concatenate([np.full(6, np.inf), hand.upper])
    x0 = np.concatenate([np.zeros(6), np.clip(hand.rest, lo[6:], hi[6:])])
    pos(jnp.asarray(x0)), jac(jnp.asarray(x0))  # compile outside the timing
    t0 = time.perf_counter()
    for b in range(n):
      p = tgt[b, :, :3, 3].reshape(-1)
      scipy.optimize.least_squares(lambda x: np.asarray(pos(jnp.asarray(x))) - p, x0,
                                   jac=lambda x: np.asarray(jac(jnp.asarray(x))), bounds=(lo, hi),
                                   method="trf")
    jax.config.update("jax_enable_x64", False)
  return 1e3 * (time.perf_counter() - t0) / n


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__)
  p.add_argument("--hands", nargs="+", default=["allegro", "shadow"])
  p.add_argument("--batches", nargs="+", type=int, default=[1, 64, 1024, 4096])
  p.add_argument("--seeds", type=int, default=8)
  p.add_argument("--iterations", nargs="+", type=int, default=[20],
                 help="LM iterations per seed to compare (the first is trojax's default)")
  p.add_argument("--solvers", nargs="+", default=["lu"], choices=ik.LINEAR_SOLVERS,
                 help="LM step linear solvers to compare (the first is trojax's default)")
  p.add_argument("--scipy", action="store_true")
  args = p.parse_args(argv)
  rows = []
  for name in args.hands:
    hand = trojax.load_hand(name)
    ref = scipy_ms_per_grasp(hand) if args.scipy else None
    for b in args.batches:
      for solver in args.solvers:
        for it in args.iterations:
          ms, compile_s, err, noisy = trojax_ms(hand, b, args.seeds, it, solver)
          rows.append([name, hand.num_joints, b, args.seeds, solver, it, ms, 1e3 * b / ms, compile_s,
                       err * 1e3, noisy * 1e3, "-" if ref is None else ref * b])
          print(rows[-1], flush=True)
  text = benchlib.table(["hand", "J", "grasps", "seeds", "solver", "LM iters", "trojax ms", "grasps/s", "compile s",
                         "median err mm", "noisy err mm", "scipy ms (1 start, CPU, x batch)"], rows)
  benchlib.record(f"IK retargeting ({benchlib.device_name()})", text +
                  "\n\nFloat32, all seeds in one vmapped program; median of repeated calls.")


if __name__ == "__main__":
  main()
