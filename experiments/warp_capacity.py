"""How many contacts and constraint rows a force check really uses, against what MuJoCo Warp is given.

  python experiments/warp_capacity.py [--hands shadow allegro] [--grasps 32] [--cone elliptic]

MuJoCo Warp allocates contacts (`naconmax`, one pool for all worlds) and constraint rows
(`njmax`, per world) up front, and its collision and solver kernels run over what is allocated.
trojax.sim.check_warp sizes both from the model's contact pairs (CONTACTS_PER_PAIR each), which no
grasp approaches. This runs bench_sim's grasps through the C MuJoCo reference of the same model
and protocol (trojax.sim.check.reference_check_grasps), recording at every step the contacts
(d.ncon) and rows (d.nefc), and prints the peak of each grasp beside the allocation, so a tighter
`SimOptions.warp_contacts` can be chosen from data. C MuJoCo's contacts are MJX's up to
multi-contact on convex pairs, hence the margin the table's last column suggests.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402
from bench_sim import grasps, loaded_hands, table_scene  # noqa: E402


def peaks(hand, desc, scene, T, q, opt):
  """(contacts, rows) peaks of each grasp over its whole check, C MuJoCo, one process: one
  reference call for the batch, which steps the grasps one after another, each on its own MjData."""
  import mujoco

  from trojax.sim import check

  step, data, out = mujoco.mj_step, [None], []

  def counting(m, d):  # the reference loop's only stepping call; this process only
    step(m, d)
    if d is not data[0]:  # the next grasp (holding d keeps its id from being reused)
      data[0] = d
      out.append([0, 0])
    out[-1][0], out[-1][1] = max(out[-1][0], d.ncon), max(out[-1][1], d.nefc)

  mujoco.mj_step = counting
  try:
    check.reference_check_grasps(hand, scene, T, q, protocol="force", options=opt, description=desc)
  finally:
    mujoco.mj_step = step
  if len(out) != len(T):
    raise SystemExit(f"warp_capacity: stepped {len(out)} MjData for {len(T)} grasps")
  return np.asarray(out)


def main(argv=None) -> None:
  from trojax.sim.build import SimOptions, build_sim
  from trojax.sim.check_warp import CONTACTS_PER_PAIR

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--hands", nargs="+", default=["shadow", "allegro"])
  p.add_argument("--grasps", type=int, default=32, help="bench_sim's distinct grasps")
  p.add_argument("--object", default="pybullet_random/000")
  p.add_argument("--cone", default="elliptic", choices=["elliptic", "pyramidal"])
  a = p.parse_args(argv)
  scene, obj_name = table_scene(a.object)
  opt = dataclasses.replace(SimOptions(), cone=a.cone)
  rows = []
  for name, hand, desc in loaded_hands(a.hands):
    T, q = grasps(hand, desc, scene, a.grasps, a.grasps)
    sim = build_sim(hand, desc, scene, "force", opt)
    pk = peaks(hand, desc, scene, T, q, opt)
    npair = int(sim.model.npair)
    rows.append([name, npair, npair * CONTACTS_PER_PAIR, int(np.median(pk[:, 0])), int(pk[:, 0].max()),
                 int(np.median(pk[:, 1])), int(pk[:, 1].max())])
    print(rows[-1], flush=True)
  text = benchlib.table(["hand", "contact pairs", "contacts allocated a world", "peak contacts (median)",
                         "peak contacts (max)", "peak rows (median)", "peak rows (max)"], rows)
  benchlib.record(f"Contacts and constraint rows a force check uses ({benchlib.device_name()})", text +
                  f"\n\nC MuJoCo (float64), force protocol, {a.cone} cones, object {obj_name}; bench_sim's "
                  f"{a.grasps} approach grasps; peaks over each grasp's 1400 steps.")


if __name__ == "__main__":
  main()
