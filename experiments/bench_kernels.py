"""Pallas kernels against their jnp references at the model's shapes (kernels/, issue 6).

  python experiments/bench_kernels.py [--grasps 256] [--presets 10M 0.2B] [--repeats 20]
                                      [--num-warps 4] [--queries 1 4] [--stages 1 2]
                                      [--chunks 256] [--blocks scene rr]

kernels.edge_softmax.pallas against kernels.edge_softmax.reference, both jitted, on the 25 links
of a graph and vmapped over grasps as the denoiser calls them, for each preset's scene block
(K = P + E = 25 + 25 keys: two segments for the kernel, as the model passes them; joined for the
reference) and robot block (K = 25), for each blocking (`--queries` a program, in a loop Triton
pipelines `--stages` deep, `--chunks` edge channels at a time): the median time of one block's
call, the edge bytes it must read (B x L x K x edge dim, bf16) over that time against HBM's
nominal bandwidth, and the largest difference between the two (weights, and edge means relative
to their largest). A GPU benchmark: on the CPU the kernel runs emulated (interpret), which says
nothing about speed, so it is skipped there.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402

from kernels import edge_softmax as ks  # noqa: E402
from trojax import model  # noqa: E402

HBM = {"H100": 3.35e12, "H200": 4.8e12}  # nominal bytes/s (SXM parts)
LINKS = 25


def hbm_bandwidth() -> float | None:
  kind = jax.devices()[0].device_kind
  return next((v for k, v in HBM.items() if k in kind), None)


def inputs(B: int, K: int, H: int, E: int, seed: int = 0):
  k1, k2, k3 = jax.random.split(jax.random.key(seed), 3)
  qe = jax.random.normal(k1, (B, LINKS, H, E), jnp.float32).astype(jnp.bfloat16)
  bias = jax.random.normal(k2, (B, LINKS, K, H), jnp.float32)
  e = jax.random.normal(k3, (B, LINKS, K, E), jnp.float32).astype(jnp.bfloat16)
  return qe, bias, e


def batched(fn, scale: float):
  """fn on (links, ...) per grasp, vmapped over grasps."""
  return jax.jit(jax.vmap(lambda qe, b, e: fn(qe, b, e, scale)))


def bench_block(B: int, K, H: int, E: int, repeats: int, warps: int, queries: int, stages: int,
                chunk: int) -> list:
  """K: the block's keys, or its key segments (the scene block's object and environment edges,
  which the kernel takes apart, as the model passes them; the reference reads them joined)."""
  segs = K if isinstance(K, tuple) else (K,)
  qe, bias, e = inputs(B, sum(segs), H, E)
  scale = 1.0 / np.sqrt(E // H)
  cuts = np.cumsum(segs)[:-1].tolist()  # the segments made outside the timed call, as the model's
  e_seg = tuple(jnp.split(e, cuts, axis=2)) if cuts else e  # two MLPs make them: no slicing copy
  kernel = lambda qe, b, e, scale: ks.pallas(qe, b, e, scale, num_warps=warps, queries=queries,
                                             stages=stages, chunk=chunk)
  reference = jax.vmap(ks.reference, in_axes=(0, 0, 0, None))
  ker, ref = batched(kernel, scale), batched(reference, scale)
  a_k, m_k = jax.block_until_ready(ker(qe, bias, e_seg))
  a_r, m_r = jax.block_until_ready(ref(qe, bias, e))
  da = float(jnp.abs(a_k - a_r).max())
  m_k, m_r = m_k.astype(jnp.float32), m_r.astype(jnp.float32)
  dm = float(jnp.abs(m_k - m_r).max() / jnp.abs(m_r).max())
  t_k = benchlib.median_seconds(lambda: jax.block_until_ready(ker(qe, bias, e_seg)), repeats=repeats)
  t_r = benchlib.median_seconds(lambda: jax.block_until_ready(ref(qe, bias, e)), repeats=repeats)
  edge_bytes = B * LINKS * sum(segs) * E * 2
  bw = hbm_bandwidth()
  frac = lambda t: "n/a" if bw is None else 100 * edge_bytes / t / bw
  return [edge_bytes / 1e6, t_r * 1e6, t_k * 1e6, t_r / t_k, frac(t_r), frac(t_k), da, dm]


def best_tilings(rows: list) -> list:
  """(preset, queries, stages, chunk) of each preset's fastest blocking summed over its blocks
  (at the first warp count and batch), among those that ran on every block."""
  total: dict = {}
  for r in rows:
    if r[1] == rows[0][1] and r[5] == rows[0][5]:
      key = (r[0], r[6], r[7], r[9])  # the stages asked for: a block may run fewer
      t = r[12] if isinstance(r[12], float) else float("inf")  # a block that failed rules it out
      total[key] = total.get(key, 0.0) + t
  best = {}
  for (name, *blocking), t in total.items():
    if t < float("inf") and (name not in best or t < best[name][1]):
      best[name] = (tuple(blocking), t)
  return [(name, *qs) for name, (qs, _) in best.items()]


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__)
  p.add_argument("--grasps", type=int, nargs="+", default=[256])
  p.add_argument("--presets", nargs="+", default=["10M", "0.2B"])
  p.add_argument("--repeats", type=int, default=20)
  p.add_argument("--num-warps", type=int, nargs="+", default=[ks.NUM_WARPS])
  p.add_argument("--queries", type=int, nargs="+", default=[1, 4])
  p.add_argument("--stages", type=int, nargs="+", default=[1, 2])
  p.add_argument("--chunks", type=int, nargs="+", default=[ks.CHUNK],
                 help="edge channels a program holds at once")
  p.add_argument("--blocks", nargs="+", default=["scene", "rr"], choices=["scene", "rr"])
  args = p.parse_args(argv)
  if jax.default_backend() != "gpu":
    sys.exit("bench_kernels: a GPU benchmark (the kernels are Triton); no GPU here")
  rows = []
  for name in args.presets:
    preset = model.preset(name)
    cfg, keys = preset.denoiser, (preset.patches.num_object, preset.patches.num_env)
    for B in args.grasps:
      for K in [{"scene": keys, "rr": LINKS}[b] for b in args.blocks]:
        for warps in args.num_warps:
          measured = {}  # (queries, stages run, chunk) -> its numbers: asked-for stages cut alike run once
          for c in args.chunks:
            for q, st in [(q, st) for q in args.queries for st in (args.stages if q > 1 else [1])]:
              run = (q, ks.fit_stages(K, cfg.heads, cfg.edge_dim, 2, st, c), c)  # what shared memory holds
              if run not in measured:
                try:
                  measured[run] = bench_block(B, K, cfg.heads, cfg.edge_dim, args.repeats, warps, *run)
                except jax.errors.JaxRuntimeError as err:  # e.g. a tiling over the shared memory
                  measured[run] = [str(err)[:60]] + [""] * 7
              label = K if isinstance(K, int) else "+".join(map(str, K))
              rows.append([name, B, label, cfg.heads, cfg.edge_dim, warps, q, st, run[1], c] + measured[run])
              print(rows[-1], flush=True)
  for name, q, st, c in best_tilings(rows):
    print(f"BEST {name} {q} {st} {c}")  # device/kernels.sh passes it to bench_sample
  text = benchlib.table(["preset", "grasps", "keys", "heads", "edge dim", "warps", "queries a program",
                         "stages", "stages run", "chunk", "edge MB", "reference µs",
                         "kernel µs", "speed-up", "reference % of HBM", "kernel % of HBM",
                         "max |Δa|", "max |Δē| / max |ē|"], rows)
  benchlib.record(f"Edge-softmax kernel against its reference ({benchlib.device_name()})", text +
                  "\n\nOne block's call on 25 links, vmapped over grasps; bf16 edges and queries, "
                  "float32 bias; medians after a warm-up call. % of HBM: the edge bytes alone over "
                  "the time, against the nominal bandwidth (H100 SXM 3.35 TB/s, H200 4.8 TB/s).")


if __name__ == "__main__":
  main()
