"""Does the force check need its 10/10 Newton/line-search iterations? C MuJoCo (float64) outcomes
of the same grasps at the default and at fewer iterations, per friction cone.

  python experiments/solver_iterations.py [--hands allegro shadow] [--grasps 128] [--fewer 4]
      [--fewer-ls N] [--cones pyramidal elliptic] [--timestep 0.01]

Why: on the GPU the MJX check is latency-bound (bench_sim: 25 ms a step at 256 grasps), and a
vmapped solver loop runs until its slowest grasp stops, so fewer iterations are a speed lever
only if they leave the protocol's outcomes alone. C MuJoCo stops each grasp's solver on its own
tolerance, so what it does at a cap is what MJX does at the same cap. `--timestep` gives the
second setting a longer step too (the same protocol seconds in fewer steps: MuJoCo Warp's cost
is per step, bench_sim), e.g. `--fewer 10 --timestep 0.01` for the step alone. Grasps as bench_sim's
(approach_grasps, palms facing the object from above, fingers closed to contact), two standoffs
(0 and 5 mm) so both successes and failures occur; object and hands from the trojax cache.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402
from bench_sim import grasps, loaded_hands, table_scene  # noqa: E402

from trojax.sim.build import SimOptions  # noqa: E402
from trojax.sim.check import reference_check_grasps  # noqa: E402


def outcomes(hand, desc, scene, T, q, cone: str, iterations: int, ls_iterations: int,
             timestep: float = SimOptions.timestep):
  opt = SimOptions(cone=cone, impratio=10.0 if cone == "elliptic" else 1.0,
                   iterations=iterations, ls_iterations=ls_iterations, timestep=timestep)
  r = reference_check_grasps(hand, scene, T, q, protocol="force", options=opt, description=desc)
  return np.asarray(r.success), np.asarray(r.displacement)


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--hands", nargs="+", default=["allegro", "shadow"])
  p.add_argument("--grasps", type=int, default=128, help="grasps per hand and standoff")
  p.add_argument("--fewer", type=int, default=4, help="the reduced Newton (and line-search) iterations")
  p.add_argument("--fewer-ls", type=int, default=None,
                 help="the reduced line-search iterations (default: --fewer)")
  p.add_argument("--cones", nargs="+", default=["pyramidal", "elliptic"], choices=["pyramidal", "elliptic"])
  p.add_argument("--timestep", type=float, default=SimOptions.timestep,
                 help="the second setting's timestep, s (default: the protocol's)")
  p.add_argument("--object", default="pybullet_random/000")
  p.add_argument("--out", type=Path, default=None, help="append the record here instead of docs/BENCHMARKS.md")
  args = p.parse_args(argv)
  full = SimOptions.iterations
  ls = args.fewer if args.fewer_ls is None else args.fewer_ls
  scene, object_name = table_scene(args.object)
  rows = []
  for name, hand, desc in loaded_hands(args.hands):
    for standoff in (0.0, 0.005):
      T, q = grasps(hand, desc, scene, args.grasps, args.grasps, seed=1, standoff=standoff)
      for cone in args.cones:
        t0 = time.perf_counter()
        sa, da = outcomes(hand, desc, scene, T, q, cone, full, full)
        sb, db = outcomes(hand, desc, scene, T, q, cone, args.fewer, ls, args.timestep)
        rows.append([name, standoff * 1e3, cone, f"{sa.sum()}/{len(sa)}", f"{sb.sum()}/{len(sb)}",
                     float(np.mean(sa == sb)), float(np.median(np.abs(da - db)) * 1e3),
                     (time.perf_counter() - t0) / (2 * len(sa)) * 1e3])
        print(rows[-1], flush=True)
  second = f"{args.fewer}/{ls}" + (f", {args.timestep * 1e3:g} ms" if args.timestep != SimOptions.timestep else "")
  text = benchlib.table(["hand", "standoff mm", "cone", f"success {full}/{full}",
                         f"success {second}", "outcomes agree",
                         "median |displacement change| mm", "ms per grasp (C, 1 core)"], rows)
  note = (f"\n\nC MuJoCo (float64), force protocol, object {object_name} ({scene.target.mass * 1e3:.0f} g); "
          f"Newton / line-search iterations {full}/{full} at {SimOptions.timestep * 1e3:g} ms (default) "
          f"against {second}; "
          f"approach grasps, seed 1.")
  benchlib.record("Force check: solver iterations (C MuJoCo)", text + note, out=args.out)


if __name__ == "__main__":
  main()
