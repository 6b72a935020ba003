"""What relaxing stage-1 grasps costs per hand, against the force check it precedes (C MuJoCo).

  python experiments/bench_relax.py [--hands procedural:1 allegro shadow] [--grasps 32]
                                    [--sink 0.001] [--object pybullet_random/000]

Stage 1 relaxes every saved grasp (trojax.sim.relax) over the force check's processes before
checking it (trojax.data.floating), so its cost adds to the check's. Grasps: palms facing
the object from above with the palm's geometry `--sink` m *into* the object's hull and the fingers
closed until contact (trojax.sim.grasps.approach_grasps with a negative stand-off), the pressed
state the lifted episodes leave (docs/BENCHMARKS.md: palm ~1 mm in). Per hand: relax's seconds
per grasp (a second call: the first holds a compile), how many it opened or backed off, the
median wrist shift, and the force check's seconds per grasp (one process, float64) with its
success before and after relaxing.
Appends to docs/BENCHMARKS.md (or TROJAX_BENCH_OUT).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402
from bench_sim import loaded_hands, target_object  # noqa: E402

from trojax.scene import Scene  # noqa: E402
from trojax.sim import reference_check_grasps  # noqa: E402
from trojax.sim.grasps import approach_grasps, sim_link_points  # noqa: E402
from trojax.sim.relax import relax_scenes  # noqa: E402


def timed(fn):
  t0 = time.perf_counter()
  out = fn()
  return out, time.perf_counter() - t0


def bench_hand(hand, desc, scene, grasps: int, sink: float) -> list:
  T, q = approach_grasps(hand, scene, grasps, seed=0, standoff=-sink, from_above=True,
                         link_points=sim_link_points(hand, desc))
  relax = lambda: relax_scenes(hand, [(scene, T, q)], description=desc)
  _, first_s = timed(relax)  # holds the one-off compile of the hand's vmapped link values
  [(T2, q2, shift)], relax_s = timed(relax)
  check = lambda T, q: reference_check_grasps(hand, scene, T, q, protocol="force", description=desc)
  before, check_s = timed(lambda: check(T, q))
  after, _ = timed(lambda: check(T2, q2))
  opened = int(np.sum(np.any(q2 != q, axis=-1)))
  backed = shift > 0
  return [hand.name, grasps, first_s, relax_s / grasps * 1e3, opened, int(backed.sum()),
          float(np.median(shift[backed]) * 1e3) if backed.any() else 0.0, check_s / grasps * 1e3,
          int(np.sum(before.success)), int(np.sum(after.success))]


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__)
  p.add_argument("--hands", nargs="+", default=["procedural:1", "allegro", "shadow"])
  p.add_argument("--grasps", type=int, default=32)
  p.add_argument("--sink", type=float, default=0.001, help="palm depth into the object's hull, m")
  p.add_argument("--object", default="pybullet_random/000")
  args = p.parse_args(argv)
  if args.grasps < 1:
    raise SystemExit(f"--grasps: {args.grasps} is not a positive count")
  mesh, object_name = target_object(args.object)
  scene = Scene.single(mesh)
  rows = []
  for _, hand, desc in loaded_hands(args.hands):
    rows.append(bench_hand(hand, desc, scene, args.grasps, args.sink))
    print(rows[-1], flush=True)
  text = benchlib.table(["hand", "grasps", "first relax call s", "relax ms/grasp", "fingers opened", "wrists backed off",
                         "median shift mm", "force check ms/grasp", "held before", "held after"], rows)
  benchlib.record(f"Relaxing stage-1 grasps ({benchlib.device_name()})", text +
                  f"\n\nObject {object_name}; palms {args.sink * 1e3:g} mm into its hull from above, fingers "
                  "closed until contact; C MuJoCo, one process, float64 (relax: collision only, no stepping; "
                  "the check: trojax.sim.reference_check_grasps, force protocol, defaults).")


if __name__ == "__main__":
  main()
