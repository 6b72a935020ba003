"""Stage-1 approach aim: the closing prior of each candidate aim, per hand.

  python experiments/bench_aim.py [--hands allegro barrett schunk_svh shadow] [--objects 'gpu[:50]'] [--envs 64]

The closing prior is the success rate of zero-action episodes in trojax.sim.grasp_env.GraspEnv
(the fingers follow the closing schedule, the wrist stays still). It is what a short PPO run starts from.
Each candidate aim (AIM_FRACTIONS x the open fingers' centroid, in the palm frame) gets the same
draws of object and approach. `EnvConfig(aim="calibrate")` keeps the best one (the gpu preset's
stage 1). Appends to docs/BENCHMARKS.md (or TROJAX_BENCH_OUT).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402

import trojax  # noqa: E402
from trojax.data import objects as objects_lib  # noqa: E402
from trojax.sim import grasp_env  # noqa: E402


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__)
  p.add_argument("--hands", nargs="+", default=["allegro", "barrett", "schunk_svh", "shadow"])
  p.add_argument("--objects", default="gpu[:50]", help="object set; its first 12 graspable primitives")
  p.add_argument("--envs", type=int, default=64, help="episodes per candidate aim")
  a = p.parse_args(argv)
  ids = [o for o in objects_lib.object_set(a.objects) if objects_lib.parse(o)[0] in objects_lib.GRASP_KINDS][:12]
  rows = []
  for name in a.hands:
    t0 = time.perf_counter()
    env = grasp_env.GraspEnv(trojax.load_hand(name), ids,
                             grasp_env.EnvConfig(aim="calibrate", calibrate_envs=a.envs))
    aims, prior = env.aim_prior
    best = int(np.argmax(prior))
    rows.append([name, " ".join(f"{100 * np.linalg.norm(x):.1f}" for x in aims),
                 " ".join(f"{p:.0%}" for p in prior), f"{prior[0]:.0%}", f"{prior[best]:.0%}",
                 f"{100 * np.linalg.norm(aims[best]):.1f}", time.perf_counter() - t0])
    print(rows[-1], flush=True)
  text = benchlib.table(["hand", "candidate aims (cm from the palm centre)", "closing prior each",
                         "palm centre", "best", "aim kept (cm)", "s (compile included)"], rows)
  benchlib.record(f"Stage-1 approach aim ({benchlib.device_name()})", text +
                  f"\n\ncommand: python experiments/bench_aim.py --hands {' '.join(a.hands)} --objects "
                  f"'{a.objects}' --envs {a.envs}; {len(ids)} objects, zero-action episodes, one "
                  "compiled rollout per hand.")


if __name__ == "__main__":
  main()
