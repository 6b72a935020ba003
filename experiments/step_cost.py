"""Where a force-check step's time goes, and what a coarser object hull saves (C MuJoCo, CPU).

  python experiments/step_cost.py [--hands allegro shadow] [--grasps 32]
                                  [--object pybullet_random/000] [--hull-vertices 32 16 8]

MuJoCo Warp runs the force check on the GPU at about 0.2 µs per world-step beyond a fixed 0.9 ms
a step (docs/BENCHMARKS.md, 2026-12-22). That marginal cost caps it near 3,600 grasps/s at any
batch, so issue 4's 10,000 needs the per-world work itself cut. This asks C MuJoCo (float64, one
core, its stage timers) which stage that work is: collision (broad and narrow phase), making
the constraints, the solver, or the smooth dynamics (kinematics, inertia and its factorisation,
velocity terms, actuation, integration). It then checks whether the object's collision hull,
capped at fewer vertices, leaves the protocol's outcomes alone: narrow-phase cost grows with the
hull's vertices, since every support query scans or climbs them.

Grasps and scene as bench_sim's (approach grasps from above, the object on a table, elliptic
cones, Newton 10/10, 5 ms). The rows with fewer vertices change only the collision hull
(hull_vertices' farthest-point subset); mesh, mass, inertia, resting pose and grasps stay.
The first row is the object as bench_sim builds it; "agree" compares each grasp's success with
that row's.
C MuJoCo's split is the CPU's, not the GPU's: it says which stage holds the per-world work, not
what MuJoCo Warp's kernels cost.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402
from bench_sim import grasps, loaded_hands, target_object  # noqa: E402

import jax  # noqa: E402

from trojax.scene import Scene, collision_shapes, make_object  # noqa: E402
from trojax.sim.build import SimOptions  # noqa: E402
from trojax.sim.check import reference_step_timers  # noqa: E402

# mjTIMER_ stages as columns (POS_COLLISION holds COL_BROAD and COL_NARROW); what the columns leave
# (the constraint projection, sensors, and what no timer covers) was 7-9% of a step here.
STAGES = ("POS_COLLISION", "COL_BROAD", "COL_NARROW", "POS_MAKE", "CONSTRAINT",
          ("POS_KINEMATICS", "POS_INERTIA"), ("VELOCITY", "ACTUATION", "ADVANCE"))


def capped(obj, vertices: int):
  """The object with its collision hull capped at `vertices`; mesh, mass and inertia unchanged."""
  return dataclasses.replace(obj, shapes=collision_shapes(obj.mesh, max_vertices=vertices))


def row(hand, desc, obj, label: str, n_grasps: int, base=None):
  scene = Scene.tabletop(obj, key=jax.random.key(0))
  T, q = grasps(hand, desc, scene, n_grasps, n_grasps)
  opt = SimOptions(cone="elliptic", impratio=10.0)
  report, t = reference_step_timers(hand, scene, T, q, options=opt, description=desc)
  step_s, steps = t["STEP"]
  share = [100 * sum(t[k][0] for k in ((s,) if isinstance(s, str) else s)) / step_s for s in STAGES]
  success = np.asarray(report.success)
  agree = "" if base is None else float(np.mean(success == base))
  verts = sum(len(g.vertices) for g in scene.target.shapes if g.vertices is not None)
  return success, [label, verts, 1e3 * scene.target.mass, int(success.sum()), agree,
                   1e6 * step_s / steps, *share]


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__)
  p.add_argument("--hands", nargs="+", default=["allegro", "shadow"])
  p.add_argument("--grasps", type=int, default=32)
  p.add_argument("--object", default="pybullet_random/000")
  p.add_argument("--hull-vertices", type=int, nargs="+", default=[32, 16, 8])
  args = p.parse_args(argv)
  mesh, label = target_object(args.object)
  obj = make_object(mesh)
  rows = []
  for name, hand, desc in loaded_hands(args.hands):
    base, r = row(hand, desc, obj, f"{name}, {label}", args.grasps)
    rows.append(r)
    print(r, flush=True)
    for n in args.hull_vertices:
      _, r = row(hand, desc, capped(obj, n), f"{name}, hull of {n}", args.grasps, base)
      rows.append(r)
      print(r, flush=True)
  text = benchlib.table(["hand, object", "hull vertices", "mass g", f"held of {args.grasps}", "agree",
                         "µs a step", "% collision", "% broad", "% narrow", "% make constraints",
                         "% solver", "% kinematics, inertia", "% velocity, actuation, integration"], rows)
  benchlib.record(f"Force-check step cost by stage, C MuJoCo ({benchlib.device_name()})", text +
                  f"\n\n`step_cost.py --grasps {args.grasps}`: bench_sim's approach grasps on a table, "
                  "elliptic cones, Newton 10/10, 5 ms; shares of mjTIMER_STEP (collision = broad + narrow + "
                  "mid-phase; the solver is mjTIMER_CONSTRAINT).")


if __name__ == "__main__":
  main()
