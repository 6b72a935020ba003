"""Grasp-check throughput: grasps checked per second by trojax.sim.check_grasps (MJX).

  python experiments/bench_sim.py [--hands allegro shadow] [--batches 256 4096]
                                  [--protocols force clutter] [--object pybullet_random/000]
                                  [--impls jax warp]

For each hand, protocol and batch: one compiled call (timed separately as "compile s") then the
median of `--repeats` calls on the same batch; grasps/s = batch / median seconds; env-steps/s
counts every simulated step of every grasp (1400 per grasp for "force", 400 for "clutter").
Grasps: palms facing the object from random directions above the table, fingers closed until
contact (trojax.sim.grasps.approach_grasps), `--distinct` of them tiled to fill the batch, so the
contact load is that of real grasps; their success rate is printed but means nothing.
Target on one H100: 10,000 grasps/s for the force protocol. `--impls` names MJX's implementations
to run, each on the same grasps: "jax" (default) and "warp" (MuJoCo Warp, force protocol only;
trojax.sim.check_warp; needs warp-lang), so their success rates should agree. `--c-workers N [M ...]` adds, per hand,
protocol and N, one timed C MuJoCo check (trojax.sim.reference_check_grasps, float64, N processes) of
the largest batch: the CPU alternative on the same machine. `--early-exit` runs each warp row also
with SimOptions.early_exit (grasps failed by the first pull dropped), the baseline in the same process;
env-steps/s counts the protocol's steps a grasp either way, not the steps simulated.

Offline machines: hands and the object come from the trojax cache (set TROJAX_CACHE to a copy);
an object that is not cached falls back to a procedural hull (said in the table), a hand that is
not cached is skipped. On the CPU only small batches are practical (`--batches 4 16`).
`--devices N` splits each call's batch over the first N devices (check_grasps(devices=N); a
batch is rounded up to a multiple of N); the count is in every row.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

# jax >= 0.10 on the CPU stalls vmapped MJX scans without this (STACK.md); harmless elsewhere.
if "--xla_cpu_enable_concurrency_optimized_scheduler" not in os.environ.get("XLA_FLAGS", ""):
  os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                             " --xla_cpu_enable_concurrency_optimized_scheduler=false").strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402

import trojax  # noqa: E402
from trojax.errors import TrojaxError  # noqa: E402
from trojax.scene import Scene, library_mesh, random_hull  # noqa: E402
from trojax.sim import check as check_mod  # noqa: E402
from trojax.sim.build import WARP_GRAPH_MODES, SimOptions  # noqa: E402
from trojax.sim.grasps import approach_grasps  # noqa: E402

STEPS = {"force": 1400, "clutter": 400}


def target_object(name: str):
  try:
    return library_mesh(name), name
  except TrojaxError as e:
    print(f"object {name!r} unavailable ({e}); using a procedural 24-point hull", file=sys.stderr)
    return random_hull(seed=0, extent=0.09), "procedural hull (seed 0, 9 cm)"


def table_scene(name: str):
  """(scene, object label): the object `name` (or target_object's fallback) resting on a table,
  the scene of bench_sim and of the experiments that share its grasps."""
  mesh, label = target_object(name)
  return Scene.tabletop(mesh, key=jax.random.key(0)), label


def load(name: str):
  from trojax.hand.library import load_description

  try:
    return trojax.load_hand(name), load_description(name)[0]
  except TrojaxError as e:
    print(f"hand {name!r} skipped: {e}", file=sys.stderr)
    return None, None


def loaded_hands(names):
  """(name, hand, description) for each of `names` that loads; the others are skipped (load says
  why on stderr)."""
  for name in names:
    hand, desc = load(name)
    if hand is not None:
      yield name, hand, desc


def grasps(hand, desc, scene, batch: int, distinct: int, *, seed: int = 0, standoff: float = 0.005):
  """`distinct` approach grasps (palm toward the object from above) tiled to `batch`."""
  from trojax.sim.grasps import sim_link_points

  T, q = approach_grasps(hand, scene, distinct, seed=seed, standoff=standoff, from_above=True,
                         link_points=sim_link_points(hand, desc))
  idx = np.arange(batch) % distinct
  return T[idx], q[idx]


def bench_one(hand, desc, scene, protocol: str, batch: int, distinct: int, repeats: int, opt,
              devices: int = 1):
  """(median s per call, compile s, success rate, reasons) for one batch of `batch` grasps, split
  over the first `devices` devices (1: the default device, as check_grasps without devices)."""
  T, q = grasps(hand, desc, scene, batch, distinct)

  def run():
    rep = check_mod.check_grasps(hand, scene, T, q, protocol=protocol, batch_size=batch,
                                 options=opt, description=desc, devices=None if devices == 1 else devices)
    jax.block_until_ready(rep.success)
    return rep

  # Each call's seconds go to stderr as it ends, so that a run cut by a device call's limit still
  # says how far it got (2026-12-25: Allegro at 32,768 printed nothing in 340 s).
  say = lambda what, s: print(f"  {protocol} {batch} grasps, {what}: {s:.2f} s", file=sys.stderr, flush=True)
  t0 = time.perf_counter()
  rep = run()
  first = time.perf_counter() - t0
  say("first call (compiles)", first)
  times = []
  for k in range(repeats):
    t0 = time.perf_counter()
    run()
    times.append(time.perf_counter() - t0)
    say(f"call {k + 1} of {repeats}", times[-1])
  sec = float(np.median(times))
  return sec, max(first - sec, 0.0), float(np.mean(np.asarray(rep.success))), rep.summary()


def early_exit_calls() -> list[tuple[int, float]]:
  """The last check's early-exit calls, (worlds, s with the copy back): close + pull 1, then
  one a later pull, from the runner check_grasps used last (WarpRunner.last_calls)."""
  runner = next(reversed(check_mod._RUNNERS.values()))[3]
  return list(getattr(runner, "last_calls", []))


def bench_c(hand, desc, scene, protocol: str, batch: int, distinct: int, workers: int, opt):
  """The same grasps in C MuJoCo (float64) over `workers` processes, one timed call (process
  start-up included: a pool is spawned per call)."""
  T, q = grasps(hand, desc, scene, batch, distinct)
  t0 = time.perf_counter()
  rep = check_mod.reference_check_grasps(hand, scene, T, q, protocol=protocol, options=opt,
                                         description=desc, workers=workers)
  return time.perf_counter() - t0, float(np.mean(rep.success))


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--hands", nargs="+", default=["allegro", "shadow"])
  p.add_argument("--batches", nargs="+", type=int, default=[256, 4096])
  p.add_argument("--protocols", nargs="+", default=["force"], choices=["force", "clutter"])
  p.add_argument("--object", default="pybullet_random/000")
  p.add_argument("--distinct", type=int, default=32, help="distinct grasps tiled over the batch")
  p.add_argument("--repeats", type=int, default=3)
  p.add_argument("--max-contact-points", type=int, default=None)
  p.add_argument("--max-geom-pairs", type=int, default=None)
  p.add_argument("--object-hull-vertices", type=int, default=None)
  p.add_argument("--iterations", type=int, default=SimOptions.iterations, help="Newton iterations")
  p.add_argument("--ls-iterations", type=int, default=SimOptions.ls_iterations, help="line-search iterations")
  p.add_argument("--cone", default="elliptic", choices=["elliptic", "pyramidal"],
                 help="pyramidal: the fast variant (impratio 1), see trojax/sim/build.py")
  p.add_argument("--c-workers", type=int, nargs="*", default=[],
                 help="also time C MuJoCo's check (reference_check_grasps) of the largest batch over N processes, per N")
  p.add_argument("--c-only", action="store_true", help="C MuJoCo rows only (no MJX compile)")
  p.add_argument("--impls", nargs="+", default=["jax"], choices=["jax", "warp"],
                 help="MJX implementations, each a row per batch (warp: force protocol only)")
  p.add_argument("--warp-contacts", type=int, nargs="+", default=[None],
                 help="warp rows: contacts allocated a world, a row each (SimOptions.warp_contacts; "
                      "default: 4 per pair)")
  p.add_argument("--warp-graph", nargs="+", default=[None], choices=[None, *WARP_GRAPH_MODES],
                 help="warp rows: CUDA graph capture modes, a row each (SimOptions.warp_graph; "
                      "default: MJX's)")
  p.add_argument("--early-exit", action="store_true",
                 help="warp rows: each also with SimOptions.early_exit (grasps failed by the first pull dropped)")
  p.add_argument("--devices", type=int, default=1,
                 help="devices each call's batch is split over (check_grasps(devices=N)); batches "
                      "should be multiples of N")
  p.add_argument("--out", type=Path, default=None, help="append the record here instead of docs/BENCHMARKS.md")
  args = p.parse_args(argv)
  if any(b % args.devices for b in args.batches):
    p.error(f"--batches: each must be a multiple of --devices {args.devices} (grasps/s counts the batch as given)")
  opt = SimOptions(max_contact_points=args.max_contact_points, max_geom_pairs=args.max_geom_pairs,
                   object_hull_vertices=args.object_hull_vertices, cone=args.cone,
                   iterations=args.iterations, ls_iterations=args.ls_iterations,
                   impratio=10.0 if args.cone == "elliptic" else 1.0)
  scene, object_name = table_scene(args.object)
  exits = (False, True) if args.early_exit else (False,)
  warp_rows = [(c, g, e) for c in args.warp_contacts for g in args.warp_graph for e in exits]  # a row each
  rows, pull_notes = [], []
  for name, hand, desc in loaded_hands(args.hands):
    for protocol in args.protocols:
      for impl in ([] if args.c_only else args.impls):
        if impl == "warp" and protocol != "force":
          continue  # MuJoCo Warp runs the force protocol only (trojax.sim.check_warp)
        for b in args.batches:
          for cap, graph, early in (warp_rows if impl == "warp" else [(None, None, False)]):
            o = dataclasses.replace(opt, impl=impl, warp_contacts=cap, warp_graph=graph, early_exit=early)
            sec, compile_s, rate, summary = bench_one(hand, desc, scene, protocol, b, args.distinct,
                                                      args.repeats, o, args.devices)
            label = ", ".join([impl] + ([f"{cap} contacts a world"] if cap else []) +
                              ([f"graph {graph}"] if graph else []) + (["early exit"] if early else []))
            rows.append([name, label, args.devices, protocol, b, b / sec, b * STEPS[protocol] / sec, sec, compile_s, rate])
            print(rows[-1], summary, flush=True)
            if early:
              calls = early_exit_calls()
              pull_notes.append(f"{name} {b} ({label}): " + ", ".join(f"{n} ({t:.2f})" for n, t in calls) +
                                f"; outside them {sec - sum(t for _, t in calls):.2f}")
              print("early exit, worlds (s) a call:", pull_notes[-1], flush=True)
      for n in args.c_workers:
        b = max(args.batches)
        sec, rate = bench_c(hand, desc, scene, protocol, b, args.distinct, n, opt)
        rows.append([name, f"C MuJoCo, {n} processes", "-", protocol, b, b / sec,
                     b * STEPS[protocol] / sec, sec, 0.0, rate])
        print(rows[-1], flush=True)
  import mujoco

  text = benchlib.table(["hand", "implementation", "devices", "protocol", "grasps", "grasps/s", "env-steps/s", "s per call",
                         "compile s", "success (hand-made)"], rows)
  knobs = "".join(f", {k} {getattr(opt, k)}" for k in ("max_contact_points", "max_geom_pairs",
                                                       "object_hull_vertices") if getattr(opt, k) is not None)
  impls = {"jax": "JAX", "warp": f"warp (MuJoCo Warp, warp-lang {_warp_version()})"}
  note = (f"\n\nMJX implementation: {'; '.join(impls[i] for i in args.impls)}. mujoco {mujoco.__version__}, float32, object {object_name} on a "
          f"table ({scene.target.mass * 1e3:.0f} g); {args.distinct} distinct hand-made grasps tiled; "
          f"Newton {opt.iterations}/{opt.ls_iterations} iterations, {opt.cone} cones (impratio "
          f"{opt.impratio:g}), timestep {opt.timestep} s{knobs}; median of {args.repeats} calls after a "
          f"compiling one.")
  if pull_notes:
    note += (" Early exit's calls in the last timed check, worlds (s, with the copy back): "
             + "; ".join(pull_notes) + " (outside: the median call less these, the host's gathers and puts).")
  if args.c_only:
    note = f"\n\nNo MJX rows (--c-only); object {object_name}, {opt.cone} cones, {args.distinct} distinct grasps tiled."
  if args.c_workers:
    note += (f" C MuJoCo rows: trojax.sim.reference_check_grasps, float64, the same options, one "
             f"call each, spawning its processes included ({os.cpu_count()} CPUs here).")
  benchlib.record(f"Simulated grasp check ({benchlib.device_name()})", text + note, out=args.out)


def _warp_version() -> str:
  try:
    import warp
    return warp.__version__
  except ImportError:
    return "not installed"


if __name__ == "__main__":
  main()
