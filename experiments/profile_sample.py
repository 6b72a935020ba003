"""Where one sampling call's time goes, kernel by kernel (issue 6): launches, memory or matmuls.

  python experiments/profile_sample.py [--presets 10M 0.2B] [--grasps 256] [--ik] [--layer-loop scan]

For each preset, `trojax.sample.denoise` (20 DDIM steps, untrained weights, bench_sample's
scene and hand; `--ik` profiles `trojax.sample`) is compiled and run once, then run `--calls`
times under jax's profiler. The Perfetto trace it writes (plain JSON) is read back: the device's
kernels, or on the CPU the XLA runtime's op events, are summed by name. The table says how busy
the device was in the calls' wall time (the rest is launch gaps and host work), how many kernels
ran and their median length, and the kernels that took the most time, with what kind each is
(matmul: cuBLAS/cuDNN gemm or an XLA dot; fusion: XLA's elementwise and reduction kernels).
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import re
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402
from bench_sample import model_flops, scene  # noqa: E402

import trojax  # noqa: E402
from trojax import model  # noqa: E402
from trojax.sample import denoise  # noqa: E402

MATMUL = re.compile(r"gemm|xmma|nvjet|cutlass|cublas|dot|matmul|wgmma", re.I)


def kernel_events(trace: dict) -> list[tuple[str, float, float]]:
  """(name, start us, duration us) of every kernel: the device's streams where the trace has a
  GPU, else the XLA CPU runtime's threads (what runs the compiled program there)."""
  names = {}
  for e in trace["traceEvents"]:
    if e.get("ph") == "M" and e.get("name") == "process_name":
      names[e["pid"]] = e["args"]["name"]
  gpu = {pid for pid, n in names.items() if "/device:GPU" in n}
  threads = {}
  for e in trace["traceEvents"]:
    if e.get("ph") == "M" and e.get("name") == "thread_name":
      threads[(e["pid"], e["tid"])] = e["args"]["name"]

  def keep(e):
    if gpu:
      return e["pid"] in gpu and "Stream" in threads.get((e["pid"], e.get("tid")), "Stream")
    thread = threads.get((e["pid"], e.get("tid")), "")
    return thread.startswith("tf_XLA") and not e["name"].startswith("ThunkExecutor")

  return [(e["name"], float(e["ts"]), float(e.get("dur", 0.0)))
          for e in trace["traceEvents"] if e.get("ph") == "X" and keep(e)]


def read_trace(log_dir: Path) -> dict:
  paths = sorted(log_dir.rglob("perfetto_trace.json.gz"))
  if not paths:
    raise SystemExit(f"profile_sample: the profiler wrote no perfetto_trace.json.gz under {log_dir}")
  with gzip.open(paths[-1]) as f:
    return json.load(f)


def kind(name: str) -> str:
  return "matmul" if MATMUL.search(name) else "fusion/other"


def profile(name: str, hand, calls: int, grasps: int, ik: bool, unroll: bool):
  params = model.init(name, key=jax.random.key(0))
  s = scene()
  run = (lambda i: trojax.sample(params, s, hand, num_grasps=grasps, key=jax.random.key(i), unroll=unroll).q) \
      if ik else (lambda i: denoise(params, s, hand, num_grasps=grasps, key=jax.random.key(i), unroll=unroll)[0])
  jax.block_until_ready(run(0))  # compile outside the trace
  with tempfile.TemporaryDirectory() as tmp:
    with jax.profiler.trace(tmp, create_perfetto_trace=True):
      t0 = time.perf_counter()
      for i in range(calls):
        jax.block_until_ready(run(i + 1))
      wall_us = (time.perf_counter() - t0) * 1e6
    events = kernel_events(read_trace(Path(tmp)))
  return params, wall_us, events


def summary(preset: str, params, grasps: int, calls: int, wall_us: float, events, top: int):
  by_name = collections.defaultdict(list)
  for n, _, d in events:
    by_name[n].append(d)
  busy = sum(d for _, _, d in events)
  flops = model_flops(params.config.denoiser, grasps) * grasps * params.config.diffusion.steps * calls
  head = [preset, grasps, f"{wall_us / calls / 1e3:.2f}", f"{busy / calls / 1e3:.2f}",
          f"{busy / wall_us:.0%}", len(events) // calls,
          f"{np.median([d for _, _, d in events]):.1f}" if events else "n/a",
          f"{sum(d for n, _, d in events if kind(n) == 'matmul') / max(busy, 1e-9):.0%}",
          f"{100 * flops / (wall_us / 1e6) / benchlib.PEAK:.1f}"]
  ranked = sorted(by_name.items(), key=lambda kv: -sum(kv[1]))[:top]
  kernels = [[preset, n[:60], kind(n), len(ds) // calls, f"{sum(ds) / calls / 1e3:.3f}",
              f"{sum(ds) / max(busy, 1e-9):.1%}", f"{np.median(ds):.1f}"] for n, ds in ranked]
  return head, kernels


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--presets", nargs="+", default=["10M", "0.2B"])
  p.add_argument("--grasps", type=int, default=256, help="grasps of one scene per call")
  p.add_argument("--calls", type=int, default=3, help="calls traced (after one untraced)")
  p.add_argument("--top", type=int, default=12, help="kernels listed per preset")
  p.add_argument("--hand", default="procedural:10")
  p.add_argument("--ik", action="store_true", help="profile trojax.sample (diffusion + IK)")
  benchlib.add_layer_loop(p)
  args = p.parse_args(argv)
  unroll = benchlib.unrolled(args.layer_loop)
  hand = trojax.load_hand(args.hand)
  heads, kernels = [], []
  for name in args.presets:
    params, wall_us, events = profile(name, hand, args.calls, args.grasps, args.ik, unroll)
    head, top = summary(name, params, args.grasps, args.calls, wall_us, events, args.top)
    heads.append(head)
    kernels += top
    print(head, flush=True)
  text = "\n\n".join([
      benchlib.table(["preset", "grasps", "ms a call", "kernel ms a call", "busy", "kernels a call",
                      "median kernel us", "matmul share of kernel time", "% of 790 TF (model FLOPs, wall)"],
                     heads),
      benchlib.table(["preset", "kernel", "kind", "runs a call", "ms a call", "share of kernel time",
                      "median us"], kernels)])
  flags = (" --ik" if args.ik else "") + ("" if args.layer_loop == "default" else f" --layer-loop {args.layer_loop}")
  benchlib.record(f"Sampling profile ({benchlib.device_name()})", text +
                  f"\n\n`python experiments/profile_sample.py --presets {' '.join(args.presets)} --grasps "
                  f"{args.grasps}{flags}`: {'trojax.sample' if args.ik else 'denoise (diffusion only)'}, "
                  f"layer loop {'unrolled' if unroll else 'scanned'}, "
                  f"hand {args.hand}, {args.calls} traced calls after one untraced, untrained weights. "
                  "Busy = summed kernel time over the calls' wall time.")


if __name__ == "__main__":
  main()
