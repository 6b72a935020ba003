"""Sampling latency with the denoiser's layer loop scanned against unrolled (issue 6's <= 50 ms).

  python experiments/bench_unroll.py [--presets 0.2B] [--grasps 16] [--repeats 5]

One scene x 16 grasps is kernel-count bound: 0.2B ran about 750 kernels a DDIM step of a few µs
each (profile.sh, 2026-12-22), and CUDA graphs over the DDIM loop changed nothing (2026-12-23).
With the layer loop as lax.scan, each layer's weights are sliced from the stacked parameters
and cast to bfloat16, and the scene nodes' keys and values projected, inside the DDIM loop: a
kernel each, every step. Unrolled, none of that depends on the step, so XLA can move it out of
the loop (on the CPU the compiled 0.2B sampler's DDIM step falls from 1,245 to 987 kernels).
This times `trojax.sample` (diffusion + IK) both ways in one process, on the same scene, hand and
untrained weights as bench_sample, with the module's default edge attention. It passes `unroll`
explicitly (trojax.sample unrolls on a GPU by default since 2026-12-24), so the scanned row stays
the baseline. First-call seconds include the compile.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402
from bench_sample import scene, timed  # noqa: E402

import trojax  # noqa: E402
from trojax import model  # noqa: E402


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--presets", nargs="+", default=["0.2B"])
  p.add_argument("--grasps", type=int, default=16, help="grasps of the one scene")
  p.add_argument("--repeats", type=int, default=5)
  p.add_argument("--hand", default="procedural:10")
  args = p.parse_args(argv)
  hand, s = trojax.load_hand(args.hand), scene()
  rows = []
  for name in args.presets:
    base = None
    params = model.init(name, key=jax.random.key(0))
    for unroll in (False, True):
      sec, first = timed(lambda i: trojax.sample(params, s, hand, num_grasps=args.grasps,
                                                 key=jax.random.key(i), unroll=unroll), args.repeats)
      base = base or sec
      rows.append([name, "unrolled" if unroll else "scan", args.grasps, sec * 1e3, base / sec, first])
      print(rows[-1], flush=True)
  text = benchlib.table(["preset", "layer loop", "grasps", "ms a call (median)", "speed-up", "first call s"], rows)
  benchlib.record(f"Sampling latency: layer loop scanned or unrolled ({benchlib.device_name()})", text +
                  f"\n\n`trojax.sample` (diffusion + IK), one scene, hand {args.hand}, untrained weights, "
                  f"median of {args.repeats} calls after the first.")


if __name__ == "__main__":
  main()
