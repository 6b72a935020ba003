"""Two evaluation orders of the denoiser timed call by call, interleaved (trojax.sample's CPU default).

  python experiments/bench_orders.py [--presets tiny 10M] [--orders factored folded]
                                     [--grasps 16] [--repeats 7] [--dtype float32]

On a small shared machine, calls run back to back vary by 10-20%, more than the difference
between two orders, and a slow minute lands on whichever order ran then. Here each repeat runs
every order once, in turn, so a slow spell touches all of them alike. Three things per preset,
all on one scene (bench_sample's), procedural hand, untrained weights (speed does not depend on
them): one DDIM step's batched denoiser forward over G graphs (`denoiser.apply` vmapped, t shared),
`trojax.sample.denoise` (diffusion only, 1 scene x G grasps) and `trojax.sample` (with IK). Each
program is compiled before timing; medians over the repeats; "speed-up" is the first order's
median over each order's. trojax.sample's `edge_attention` default off a GPU rests on this.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402
from bench_sample import block, forward_program, scene  # noqa: E402

import trojax  # noqa: E402
from trojax import model  # noqa: E402
from trojax.model.denoiser import EDGE_ATTENTION  # noqa: E402
from trojax.sample import denoise  # noqa: E402


def ready(grasps):
  """Blocks until every field of a Grasps is computed."""
  return block([getattr(grasps, f.name) for f in dataclasses.fields(grasps)])


def interleaved(fns: dict, repeats: int) -> dict:
  """order -> median seconds, each repeat calling every order once in turn (after a warm-up)."""
  times = {k: [] for k in fns}
  for fn in fns.values():
    fn()
  for _ in range(repeats):
    for k, fn in fns.items():
      t0 = time.perf_counter()
      fn()
      times[k].append(time.perf_counter() - t0)
  return {k: float(np.median(v)) for k, v in times.items()}


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--presets", nargs="+", default=["tiny", "10M"])
  p.add_argument("--orders", nargs="+", default=["factored", "folded"], choices=EDGE_ATTENTION)
  p.add_argument("--grasps", type=int, default=16, help="graphs of the forward; grasps of the one scene")
  p.add_argument("--repeats", type=int, default=7)
  p.add_argument("--dtype", choices=("preset", "float32", "bfloat16"), default="preset",
                 help="the denoiser's matmul dtype (preset: the preset's own; tiny is float32, the rest bfloat16)")
  p.add_argument("--hand", default="procedural:10")
  args = p.parse_args(argv)
  if len(args.orders) < 2:
    p.error("--orders: name at least two orders to compare")
  hand, s, G, rows = trojax.load_hand(args.hand), scene(), args.grasps, []
  for name in args.presets:
    cfg = model.preset(name)
    if args.dtype != "preset":
      cfg = dataclasses.replace(cfg, denoiser=dataclasses.replace(cfg.denoiser, dtype=args.dtype))
    params = model.init(cfg, key=jax.random.key(0))
    calls = iter(range(1, 1_000_000))
    what = {
        f"one DDIM step's forward, {G} graphs": lambda o: forward_program(
            params, dataclasses.replace(cfg.denoiser, edge_attention=o), hand, G)[0],
        f"denoise, 1 scene x {G} grasps": lambda o: lambda: block(denoise(
            params, s, hand, num_grasps=G, key=jax.random.key(next(calls)), edge_attention=o)),
        f"sample with IK, 1 scene x {G} grasps": lambda o: lambda: ready(trojax.sample(
            params, s, hand, num_grasps=G, key=jax.random.key(next(calls)), edge_attention=o)),
    }
    for label, make in what.items():
      med = interleaved({o: make(o) for o in args.orders}, args.repeats)
      base = med[args.orders[0]]
      rows.append([name, cfg.denoiser.dtype, label, *(med[o] * 1e3 for o in args.orders),
                   *(base / med[o] for o in args.orders[1:])])
      print(rows[-1], flush=True)
  header = ["preset", "dtype", "what", *(f"{o} ms" for o in args.orders),
            *(f"speed-up {o}" for o in args.orders[1:])]
  benchlib.record(f"Evaluation orders interleaved call by call ({benchlib.device_name()})",
                  benchlib.table(header, rows) +
                  f"\n\nMedians of {args.repeats} repeats, each calling every order once in turn, after a "
                  f"warm-up call; hand {args.hand}; untrained weights; 20 DDIM steps; IK with trojax.ik's "
                  f"defaults. Speed-up: {args.orders[0]}'s median over each order's.")


if __name__ == "__main__":
  main()
