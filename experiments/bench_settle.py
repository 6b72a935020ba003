"""Stage 3's obstacle settling in MJX: every contact against the deepest few per body.

  python experiments/bench_settle.py --data DIR [--per-body 0 8 4] [--groups 6] [--group 4]

Rebuilds clutter scenes (trojax.scene.clutter.build_scenes) for the annotations of a dataset
(`--data`, e.g. the main job's runs/tiny/data): per target, up to `--group` rows settle together,
in the environment kinds table, shelf, box in turn, from the same seeds for every setting. MJX
emits a fixed number of contacts per geom pair whether or not they touch: for 15 obstacle boxes,
a static target and walls, ~180 box-box pairs x 4 contacts, ~2,900 constraint rows every step.
`--per-body N` keeps the deepest N x K of them (trojax.sim.settle.SettleOptions.contacts_per_body,
MJX's max_contact_points; 0: all). Reported per setting: the seconds of all calls (compiles
included, one per environment kind), the median of the later calls, obstacles kept, and the
deepest penetration between the settled bodies and everything else measured by C MuJoCo (which
drops no contact) on the final poses: a limit that drops a real contact shows up there.
Appends to docs/BENCHMARKS.md (or TROJAX_BENCH_OUT).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402

from trojax.data import load  # noqa: E402
from trojax.data.objects import scene_object  # noqa: E402
from trojax.scene.clutter import ClutterOptions, build_scenes  # noqa: E402
from trojax.sim.settle import settler  # noqa: E402

KINDS = ("table", "shelf", "box")
HEADER = ["contacts per body", "calls", "total s", "median later call s", "obstacles kept", "median deepest mm",
          "max deepest mm"]


def groups(ds, group: int, limit: int) -> list[tuple]:
  """[(hand name, target id, row indices)] of up to `group` annotations per target."""
  by = defaultdict(list)
  for i in range(len(ds)):
    a = ds[i]
    by[(a.hand, a.target_id)].append(i)
  out = [(h, t, rows[:group]) for (h, t), rows in sorted(by.items())]
  return out[:limit]


def run(ds, gs, per_body: int, hand_cache: dict) -> dict:
  from trojax.hand.library import load_hand

  opt = ClutterOptions()
  opt = dataclasses.replace(opt, settle=dataclasses.replace(opt.settle, contacts_per_body=per_body))
  times, kept, depth = [], 0, []
  for n, (h, target, rows) in enumerate(gs):
    hand = hand_cache.setdefault(h, load_hand(h))
    T_wo = np.stack([ds[i].T_world_object for i in rows])
    T_wr = np.stack([ds[i].T_world_root for i in rows])
    q = np.stack([ds[i].q for i in rows])
    t0 = time.perf_counter()
    scenes = build_scenes(hand, target, T_wo, T_wr, q, kind=KINDS[n % len(KINDS)], pool="primitives",
                          num_obstacles=15, seed=n, options=opt)
    times.append(time.perf_counter() - t0)
    for cs in scenes:
      if cs is None:
        continue
      kept += len(cs.obstacle_ids)
      depth.append(penetration(cs, opt))
  return dict(times=times, kept=kept, depth=depth)


def penetration(cs, opt: ClutterOptions) -> float:
  """m, the deepest contact among a clutter scene's settled obstacles, target and environment,
  in C MuJoCo on the settle model (box geometry, as settled), only the kept obstacles present."""
  import mujoco

  from trojax.sim.settle import _qpos, _quats

  obstacles = [scene_object(i) for i in cs.obstacle_ids]
  if not obstacles:
    return 0.0
  s = settler(obstacles, cs.env, [scene_object(cs.object_id)], dataclasses.replace(opt.settle, contacts_per_body=0))
  m = copy.copy(s.model)
  Tsb = cs.T_world_object[None] @ s.T_object_static
  m.body_pos[list(s.static_ids)] = Tsb[:, :3, 3]
  m.body_quat[list(s.static_ids)] = _quats(Tsb[:, :3, :3])
  d = mujoco.MjData(m)
  d.qpos[:] = _qpos((cs.T_world_obstacles @ s.T_object_body)[None])[0]
  mujoco.mj_forward(m, d)
  return float(max(0.0, -min((d.contact[i].dist for i in range(d.ncon)), default=0.0)))


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__)
  p.add_argument("--data", required=True, help="a trojax dataset folder (trojax.data.load)")
  p.add_argument("--per-body", nargs="+", type=int, default=[0, 8, 4],
                 help="contacts kept per obstacle (SettleOptions.contacts_per_body; 0: all)")
  p.add_argument("--groups", type=int, default=6, help="targets (one build_scenes call each)")
  p.add_argument("--group", type=int, default=4, help="rows per call (the tiny preset's scene_group)")
  a = p.parse_args(argv)
  ds = load(a.data)
  gs = groups(ds, a.group, a.groups)
  if not gs:
    raise SystemExit(f"--data {a.data}: no annotations")
  hands, rows = {}, []
  for pb in a.per_body:
    r = run(ds, gs, pb, hands)
    t = np.asarray(r["times"])
    later = t[len(KINDS):] if len(t) > len(KINDS) else t
    rows.append([pb or "all", len(t), round(float(t.sum()), 1), round(float(np.median(later)), 2),
                 r["kept"], round(float(np.median(r["depth"])) * 1e3, 2), round(float(np.max(r["depth"])) * 1e3, 2)])
    print(benchlib.table(HEADER, rows[-1:]), flush=True)
  text = benchlib.table(HEADER, rows)
  text += (f"\n\n{len(gs)} build_scenes calls of up to {a.group} rows from {a.data} (15 primitive obstacles, "
           f"kinds {', '.join(KINDS)} in turn, the same seeds per setting); 'total' includes one compile per kind "
           "and setting; deepest: C MuJoCo contacts on the settled poses (box geometry), per scene.\n")
  benchlib.record("Stage-3 settling: MJX's deepest contacts only", text)


if __name__ == "__main__":
  main()
