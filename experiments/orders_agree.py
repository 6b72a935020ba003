"""Do the denoiser's evaluation orders compute one function on this device, at the presets' sizes?

  python experiments/orders_agree.py [--presets 10M 0.2B] [--orders factored fused folded fused_mlp]

The tests check the orders against each other on the CPU, with the Pallas kernels emulated and a
float32 `tiny` model; this runs the real kernels (Triton on a GPU) in the presets' bf16. One
batched denoiser forward of G random noisy graphs (procedural hand, a random scene, timestep
500) per order, against "factored": the largest difference over the output noise, relative to
the largest output. Untrained weights jiggled off their adaLN-zero start, so that every block
and both edge MLP layers act. Prints a table and appends it to docs/BENCHMARKS.md (or
TROJAX_BENCH_OUT).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402

import trojax  # noqa: E402
from trojax import model  # noqa: E402
from trojax.model.denoiser import EDGE_ATTENTION  # noqa: E402

from bench_sample import forward_program  # noqa: E402


def jiggled(params, scale: float = 0.02):
  leaves, tdef = jax.tree.flatten(params.denoiser)
  keys = jax.random.split(jax.random.key(7), len(leaves))
  noisy = [x + scale * jax.random.normal(k, x.shape, x.dtype) for x, k in zip(leaves, keys)]
  return dataclasses.replace(params, denoiser=tdef.unflatten(noisy))


def outputs(params, order: str, hand, graphs: int):
  """The batched forward of bench_sample's forward row (G random graphs on its scene, timestep
  500) in `order`, as float64."""
  cfg = dataclasses.replace(params.config.denoiser, edge_attention=order)
  return np.asarray(forward_program(params, cfg, hand, graphs)[0](), np.float64)


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__)
  p.add_argument("--presets", nargs="+", default=["10M", "0.2B"])
  p.add_argument("--orders", nargs="+", default=["fused", "folded", "fused_mlp"], choices=EDGE_ATTENTION)
  p.add_argument("--graphs", type=int, default=64)
  p.add_argument("--hand", default="procedural:10")
  args = p.parse_args(argv)
  hand = trojax.load_hand(args.hand)
  rows = []
  for name in args.presets:
    params = jiggled(model.init(name, key=jax.random.key(0)))
    base = outputs(params, "factored", hand, args.graphs)
    top = np.abs(base).max()
    for order in args.orders:
      diff = np.abs(outputs(params, order, hand, args.graphs) - base)
      rows.append([name, order, params.config.denoiser.dtype, args.graphs, top, diff.max() / top,
                   np.median(diff) / top])
      print(rows[-1], flush=True)
  benchlib.record(f"Evaluation orders against factored ({benchlib.device_name()})",
                  benchlib.table(["preset", "order", "dtype", "graphs", "max abs output",
                                  "max abs difference / max abs output",
                                  "median abs difference / max abs output"], rows) +
                  "\n\nOne batched forward at timestep 500, untrained weights jiggled by 0.02; hand "
                  f"{args.hand}; the kernels as this device runs them.")


if __name__ == "__main__":
  main()
