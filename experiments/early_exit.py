"""Would the force check get faster by dropping failed grasps between pulls? A C MuJoCo count and
a projection onto MuJoCo Warp's measured GPU step cost.

  python experiments/early_exit.py [--hands allegro shadow] [--grasps 128] [--workers 2]

Why: the force protocol succeeds only if the object's largest travel over all six pulls stays
within MAX_DISPLACEMENT, so a grasp that has passed it after pull k has failed for good, and the
pulls after k cannot change its outcome. So a batched check can run pull by pull and compact the
batch between pulls (SimOptions(impl="warp", early_exit=True) does, once: after the first). Whether that pays depends
on when grasps fail, which this script counts in C MuJoCo (trojax.sim.check.reference_travel_by_pull,
float64), and on how MuJoCo Warp's step time scales with the batch. On the H100 (docs/BENCHMARKS.md, 2026-12-22) a step costs a + b * N
for N worlds, fitted through the 4,096- and 16,384-grasp rows (MEASURED below). The projection
is that model, not a measurement: it ignores the host round trip and the compiles of each new
batch size between pulls (early_exit rounds the sizes up to powers of two, which bounds them).

Grasps: bench_sim's own set (32 distinct approach grasps, seed 0, 5 mm standoff), whose
throughput the GPU rows measured, and `--grasps` more at seed 1 with 0 and 5 mm standoffs (as in
solver_iterations.py). Elliptic cones, impratio 10, as on the GPU.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402
from bench_sim import grasps, loaded_hands, table_scene  # noqa: E402

from trojax.sim.build import SimOptions  # noqa: E402
from trojax.sim.check import CLOSE_S, FORCE_S, MAX_DISPLACEMENT, reference_travel_by_pull  # noqa: E402

# MuJoCo Warp's step on one H100 as a + b * N (s, s per world), from bench_sim's rows at 4,096 and
# 16,384 grasps x 1,400 steps (docs/BENCHMARKS.md, 2026-12-22): Shadow 1,675 and 2,631 grasps/s,
# Allegro 1,918 and 3,164.
MEASURED = {"shadow": ((4096, 1675.0), (16384, 2631.0)), "allegro": ((4096, 1918.0), (16384, 3164.0))}
# Steps of the closing phase and of each of the six pulls, and of a whole grasp.
PHASE_STEPS_7 = np.array([round(CLOSE_S / SimOptions.timestep)] + [round(FORCE_S / SimOptions.timestep)] * 6)
STEPS = int(PHASE_STEPS_7.sum())


def step_cost(hand: str) -> tuple[float, float]:
  """(a s, b s per world) of the step-time line through the two measured rows."""
  (n1, r1), (n2, r2) = MEASURED[hand]
  t1, t2 = n1 / r1 / STEPS, n2 / r2 / STEPS
  b = (t2 - t1) / (n2 - n1)
  return t1 - b * n1, b


def alive_by_phase(travel_Gx6) -> np.ndarray:
  """(7,) fraction of grasps still simulated in the closing phase and each pull, if a grasp is
  dropped after the first pull that leaves it beyond MAX_DISPLACEMENT (non-finite ones run on)."""
  failed_Gx6 = travel_Gx6 > MAX_DISPLACEMENT
  # Alive in pull k (1-based) unless some pull before k failed it; everyone closes and pulls once.
  before_Gx6 = np.concatenate([np.zeros((len(travel_Gx6), 1), bool), np.cumsum(failed_Gx6, 1)[:, :-1] > 0], 1)
  return np.concatenate([[1.0], 1.0 - before_Gx6.mean(0)])


def grasps_per_second(a: float, b: float, n: float, alive_7: np.ndarray) -> float:
  """n grasps over the phases' steps, each phase's step at a + b * (its alive worlds)."""
  return n / float(np.sum(PHASE_STEPS_7 * (a + b * n * alive_7)))


def asymptote(b: float, alive_7: np.ndarray) -> float:
  """grasps/s as the batch grows without bound (a's share vanishes)."""
  return 1.0 / (b * float(np.sum(PHASE_STEPS_7 * alive_7)))


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--hands", nargs="+", default=["allegro", "shadow"], choices=sorted(MEASURED))
  p.add_argument("--grasps", type=int, default=128, help="grasps per standoff beside bench_sim's 32")
  p.add_argument("--workers", type=int, default=2, help="C MuJoCo processes")
  p.add_argument("--object", default="pybullet_random/000")
  p.add_argument("--out", type=Path, default=None,
                 help="append the record here instead of docs/BENCHMARKS.md")
  args = p.parse_args(argv)
  opt = SimOptions(cone="elliptic", impratio=10.0)
  scene, object_name = table_scene(args.object)
  rows = []
  for name, hand, desc in loaded_hands(args.hands):
    a, b = step_cost(name)
    sets = [("bench_sim's 32 (seed 0, 5 mm)", 32, 0, 0.005)]
    sets += [(f"{args.grasps} (seed 1, {s * 1e3:g} mm)", args.grasps, 1, s) for s in (0.0, 0.005)]
    for label, n, seed, standoff in sets:
      T, q = grasps(hand, desc, scene, n, n, seed=seed, standoff=standoff)
      travel = reference_travel_by_pull(hand, scene, T, q, options=opt, description=desc,
                                        progress=True, workers=args.workers)
      alive = alive_by_phase(travel)
      held = int((np.isfinite(travel[:, -1]) & (travel[:, -1] <= MAX_DISPLACEMENT)).sum())
      work = float(np.sum(PHASE_STEPS_7 * alive)) / STEPS
      rows.append([name, label, f"{held}/{n}", " ".join(f"{x:.2f}" for x in alive[1:]), work,
                   grasps_per_second(a, b, 16384, np.ones(7)), grasps_per_second(a, b, 16384, alive),
                   asymptote(b, np.ones(7)), asymptote(b, alive)])
      print(rows[-1], flush=True)
  text = benchlib.table(["hand", "grasps", "held (C)", "alive in pulls 1-6", "world-steps kept",
                         "16,384: grasps/s now (fit)", "16,384: with early exit (projected)",
                         "asymptote now", "asymptote with early exit"], rows)
  fits = "; ".join(f"{h} a = {step_cost(h)[0] * 1e3:.3f} ms, b = {step_cost(h)[1] * 1e6:.3f} µs a world"
                   for h in args.hands)
  note = (f"\n\nC MuJoCo (float64), force protocol, object {object_name} ({scene.target.mass * 1e3:.0f} g) "
          f"on a table, elliptic cones (impratio 10), Newton {opt.iterations}/{opt.ls_iterations}, "
          f"{opt.timestep * 1e3:g} ms, {STEPS} steps a grasp. Step cost on the H100 (MuJoCo Warp, "
          f"fit through two measured rows): {fits}. Projections ignore the host round trip and "
          f"recompiles between pulls.")
  benchlib.record(f"Early exit of failed grasps in the force check ({benchlib.device_name()})", text + note,
                  out=args.out)


if __name__ == "__main__":
  main()
