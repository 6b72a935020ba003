"""Where the force check's GPU time goes on MuJoCo Warp, kernel by kernel (issue 4).

  python experiments/profile_sim.py [--hands allegro shadow] [--batches 4096 16384]
                                    [--graph NONE] [--object pybullet_random/000] [--phase-s 0.2]

bench_sim measures MuJoCo Warp's step at about 0.9 ms fixed plus 0.2 µs a world (H100,
2026-12-22), and 10,000 grasps/s needs the per-world part cut about 3x. C MuJoCo's stage timers
(experiments/step_cost.py) split a CPU step, not the GPU's kernels. This profiles one whole
force check (bench_sim's grasps, elliptic cones, 1,400 steps) under jax's profiler at two batch
sizes and reads the device's kernels back from the trace (profile_sample's reader). For each
kernel it gives the µs a step at each batch and the slope between them, the ns a world-step:
which kernels hold the per-world cost, and which the fixed one (launches and small kernels).
XLA's own kernels and copies between the steps show up beside MuJoCo Warp's, so a copy of the
Data a step would be seen.

`--graph NONE` (the default here) launches every kernel on its own, so the trace names them all;
a CUDA graph (MJX's default, WARP) may show as one launch. Kernel times are the GPU's either
way; the wall time a step under NONE includes launch overhead that graphs hide, so take the
fixed cost from bench_sim. Where the trace has no GPU (a CPU run) it lists the XLA CPU
runtime's ops, which tests the script, not the GPU.

Under NONE every step launches its kernels from the host, so the whole check is host-bound: on an
H200 the 1,024-world check took 59 s traced, and the 4,096 one did not fit a 330 s call
(2026-12-24). `--phase-s S` shortens the closing and each of the six pulls to S seconds (S = 0.2:
40 steps each, 280 in all) for the profile alone: the kernels and their cost a step are the
check's, the outcomes are not (the "success" of such a run means nothing).
"""

from __future__ import annotations

import argparse
import collections
import re
import sys
import tempfile
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402
from bench_sim import STEPS, grasps, loaded_hands, table_scene  # noqa: E402
from profile_sample import kernel_events, read_trace  # noqa: E402

from trojax.sim import check as check_mod  # noqa: E402
from trojax.sim import check_warp  # noqa: E402
from trojax.sim.build import WARP_GRAPH_MODES, SimOptions  # noqa: E402

# Warp names a kernel <module path>.<function>_<hash>_cuda_kernel_forward; the function is enough.
_WARP_NAME = re.compile(r"(?:[\w.]*\.)?(\w+?)(?:_[0-9a-f]{7,})?_cuda_kernel_forward")


def short(name: str) -> str:
  m = _WARP_NAME.search(name)
  return ("warp " + m.group(1)) if m else name[:70]


def profiled_check(hand, desc, scene, batch: int, distinct: int, opt) -> tuple[float, list]:
  """(wall s, kernel events) of one force check of `batch` grasps, compiled beforehand."""
  T, q = grasps(hand, desc, scene, batch, distinct)
  run = lambda: jax.block_until_ready(check_mod.check_grasps(
      hand, scene, T, q, protocol="force", batch_size=batch, options=opt, description=desc).success)
  run()  # compile (and MuJoCo Warp's kernels) outside the trace
  with tempfile.TemporaryDirectory() as tmp:
    with jax.profiler.trace(tmp, create_perfetto_trace=True):
      t0 = time.perf_counter()
      run()
      wall = time.perf_counter() - t0
    events = kernel_events(read_trace(Path(tmp)))
  return wall, events


def per_step(events, steps: int) -> dict[str, tuple[float, float]]:
  """kernel -> (launches a step, µs a step)."""
  by = collections.defaultdict(list)
  for n, _, d in events:
    by[short(n)].append(d)
  return {n: (len(ds) / steps, sum(ds) / steps) for n, ds in by.items()}


# A kernel MuJoCo Warp launches once a step (the geoms' world poses, in kinematics): its launches
# count the steps the trace holds. On an H200 (2026-12-25) it showed 0.2 launches a step, with the
# other once-a-step kernels, so that trace held about a fifth of the steps' kernels.
ONCE_A_STEP = "warp _geom_local_to_global"


def traced_steps(table: dict, steps: int) -> str:
  """The steps whose kernels the trace holds, counted by ONCE_A_STEP's launches ("-" without it)."""
  return f"{table[ONCE_A_STEP][0] * steps:.0f} of {steps}" if ONCE_A_STEP in table else "-"


def _busy(table: dict) -> float:
  """µs of kernel time a step, all kernels."""
  return sum(us for _, us in table.values())


def shorten_phases(phase_s: float, timestep: float) -> int:
  """Sets MuJoCo Warp's check to close and pull for `phase_s` seconds each (read when its program
  is traced); the steps of one check."""
  check_warp.CLOSE_S = check_warp.FORCE_S = phase_s
  return 7 * int(round(phase_s / timestep))


def top_kernels(table: dict, top: int) -> list[tuple[str, float, float]]:
  """The `top` kernels of one batch's table by µs a step: (name, launches a step, µs a step)."""
  return [(n, c, us) for n, (c, us) in sorted(table.items(), key=lambda kv: -kv[1][1])[:top]]


def rows_for(hand_name: str, batches, walls, tables, top: int, steps: int):
  """The head row per batch, and the `top` kernels by µs a step at the largest batch, with the
  slope between the smallest and largest batch in ns a world-step ("-" for one batch)."""
  lo, hi = batches[0], batches[-1]
  heads = [[hand_name, b, f"{wall * 1e3 / steps:.3f}", f"{_busy(t) / 1e3:.3f}",
            f"{_busy(t) * steps / (wall * 1e6):.0%}", f"{sum(n for n, _ in t.values()):.0f}",
            f"{b / wall:,.0f}", traced_steps(t, steps)] for b, wall, t in zip(batches, walls, tables)]
  t_lo, t_hi = tables[0], tables[-1]
  busy_hi = _busy(t_hi)
  slope = lambda a, b: f"{(b - a) * 1e3 / (hi - lo):.2f}" if hi > lo else "-"
  kernels = [[hand_name, name, f"{n:.1f}", f"{t_lo.get(name, (0.0, 0.0))[1]:.1f}", f"{us:.1f}",
              f"{us / busy_hi:.1%}", slope(t_lo.get(name, (0.0, 0.0))[1], us)]
             for name, n, us in top_kernels(t_hi, top)]
  return heads, kernels, slope(_busy(t_lo), busy_hi)


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--hands", nargs="+", default=["allegro", "shadow"])
  p.add_argument("--batches", nargs="+", type=int, default=[4096, 16384],
                 help="batch sizes, ascending: the slope is taken between the first and last (none for one)")
  p.add_argument("--graph", default="NONE", choices=WARP_GRAPH_MODES, help="SimOptions.warp_graph")
  p.add_argument("--object", default="pybullet_random/000")
  p.add_argument("--distinct", type=int, default=32)
  p.add_argument("--top", type=int, default=25, help="kernels listed per hand")
  p.add_argument("--phase-s", type=float, default=None,
                 help="seconds of closing and of each pull, for the profile alone (default: the protocol's 1 s)")
  p.add_argument("--out", type=Path, default=None, help="append the record here instead of docs/BENCHMARKS.md")
  args = p.parse_args(argv)
  if sorted(set(args.batches)) != args.batches or min(args.batches) < 1:
    p.error(f"--batches: distinct positive sizes in ascending order, got {args.batches}")
  opt = SimOptions(cone="elliptic", impratio=10.0, impl="warp", warp_graph=args.graph)
  if args.phase_s is not None and not 0 < args.phase_s <= 1:
    p.error(f"--phase-s: seconds in (0, 1], got {args.phase_s}")
  steps = STEPS["force"] if args.phase_s is None else shorten_phases(args.phase_s, opt.timestep)
  scene, object_name = table_scene(args.object)
  heads, kernels, slopes = [], [], []
  for name, hand, desc in loaded_hands(args.hands):
    walls, tables = [], []
    for b in args.batches:
      wall, events = profiled_check(hand, desc, scene, b, args.distinct, opt)
      walls.append(wall)
      tables.append(per_step(events, steps))
      print(f"{name} {b}: {wall:.2f} s, {len(events)} kernels, steps traced {traced_steps(tables[-1], steps)}",
            flush=True)
      # at once, so a run cut by a device call's limit still says where this batch's time went
      for kernel, n, us in top_kernels(tables[-1], args.top):
        print(f"  {kernel}: {n:.1f} launches, {us:.1f} us a step", flush=True)
    h, k, slope = rows_for(name, args.batches, walls, tables, args.top, steps)
    heads += h
    kernels += k
    slopes.append(f"{name} {slope}")
    for r in h + k:
      print(r, flush=True)
  lo, hi = args.batches[0], args.batches[-1]
  text = "\n\n".join([
      benchlib.table(["hand", "grasps", "wall ms a step", "kernel ms a step", "busy", "kernels a step",
                      "grasps/s (traced)", "steps traced"], heads),
      benchlib.table(["hand", "kernel", "launches a step", f"µs a step at {lo}", f"µs a step at {hi}",
                      f"share at {hi}", "ns a world-step (slope)"], kernels)])
  phases = "" if args.phase_s is None else f" --phase-s {args.phase_s}"
  note = (f"\n\n`python experiments/profile_sim.py --hands {' '.join(args.hands)} --batches "
          f"{' '.join(map(str, args.batches))} --graph {args.graph}{phases}`: one traced force check per batch "
          f"after a compiling one, bench_sim's grasps ({args.distinct} distinct, tiled), object "
          f"{object_name}, elliptic cones (impratio 10), Newton {opt.iterations}/{opt.ls_iterations}, "
          f"{opt.timestep} s, {steps} steps. Busy = summed kernel time over the call's wall "
          f"time. Steps traced: {ONCE_A_STEP}'s launches; where fewer than all, read the "
          f"shares, not the µs. Slope of all kernels together, ns a world-step: {', '.join(slopes)}.")
  benchlib.record(f"Force-check kernel profile, MuJoCo Warp ({benchlib.device_name()})", text + note,
                  out=args.out)


if __name__ == "__main__":
  main()
