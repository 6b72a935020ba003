"""Shared benchmark plumbing: median timing, a printed table, and a record in docs/BENCHMARKS.md."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PEAK = 790e12  # bf16 FLOP/s measured on the H100/H200 here: utilisation's denominator


def model_flops(denoiser_cfg, **kw) -> float:
  """Model FLOPs of one graph forward, whatever order runs: `denoiser.flops` (its keywords) of the
  folded order, the cheapest evaluation of the same function, so every order is charged for the
  same work (before 2026-12-24 the factored count: 1.56x 10M's, 1.25x 0.2B's)."""
  import dataclasses

  from trojax.model import denoiser

  return denoiser.flops(dataclasses.replace(denoiser_cfg, edge_attention="folded"), **kw)


def train_flops_per_sample(model_cfg) -> float:
  """Model FLOPs of one training sample: one graph at N_t noise levels, N_t forwards that share
  its scene (`model_flops`), forward + backward ~ 3 forwards."""
  n_t = model_cfg.diffusion.num_t
  return 3 * n_t * model_flops(model_cfg.denoiser, graphs_per_scene=n_t)


def add_layer_loop(parser) -> None:
  parser.add_argument("--layer-loop", choices=("default", "scan", "unrolled"), default="default",
                      help="the denoiser's layer loop: trojax.sample's default (unrolled on a GPU) or as named")


def unrolled(layer_loop: str) -> bool:
  """--layer-loop's choice as trojax.sample's `unroll`, "default" resolved as the sampler
  resolves it (unrolled on a GPU), so that a row can say which loop ran."""
  return jax.default_backend() == "gpu" if layer_loop == "default" else layer_loop == "unrolled"


def median_seconds(fn, *, repeats: int = 7, min_time: float = 0.2) -> float:
  """Median wall time of fn() (which must block until done), after one warm-up call."""
  fn()
  times = []
  t_end = time.perf_counter() + min_time
  while len(times) < repeats or (time.perf_counter() < t_end and len(times) < 50):
    t0 = time.perf_counter()
    fn()
    times.append(time.perf_counter() - t0)
  return float(np.median(times))


def device_name() -> str:
  d = jax.devices()[0]
  if d.platform == "cpu":
    return f"CPU ({os.cpu_count()} cores, {platform.processor() or platform.machine()})"
  return f"{d.platform.upper()} {d.device_kind}"


def commit() -> str:
  if os.environ.get("TROJAX_COMMIT"):
    return os.environ["TROJAX_COMMIT"]
  try:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True, check=True).stdout.strip()
  except Exception:
    return "unknown"


def table(header: list[str], rows: list[list]) -> str:
  cells = [header] + [[_fmt(c) for c in r] for r in rows]
  w = [max(len(r[k]) for r in cells) for k in range(len(header))]
  line = lambda r: "| " + " | ".join(c.ljust(w[k]) for k, c in enumerate(r)) + " |"
  return "\n".join([line(cells[0]), "|" + "|".join("-" * (x + 2) for x in w) + "|"] + [line(r) for r in cells[1:]])


def _fmt(c) -> str:
  if isinstance(c, float):
    return f"{c:.3g}" if abs(c) < 1000 else f"{c:,.0f}"
  return str(c)


def record(title: str, text: str, *, out: Path | None = None) -> None:
  """Prints and appends a dated section to docs/BENCHMARKS.md (or to `out`, e.g. on the GPU box)."""
  head = (f"\n## {title}\n{datetime.date.today().isoformat()} · {device_name()} · jax {jax.__version__} · "
          f"commit {commit()}\n\n")
  print(head + text)
  path = out or Path(os.environ.get("TROJAX_BENCH_OUT", ROOT / "docs" / "BENCHMARKS.md"))
  path.parent.mkdir(parents=True, exist_ok=True)
  with open(path, "a") as f:
    f.write(head + text + "\n")
