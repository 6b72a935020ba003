"""The force check's memory on MuJoCo Warp, per batch size: compiled, not run (issue 4).

  python experiments/sim_memory.py [--hands allegro shadow] [--batches 256 2048]
                                   [--query-chunks 1024 0] [--object pybullet_random/000]

Allegro at 32,768 grasps ran out of memory on an H100 (2026-12-25): XLA planned 79.8 GiB for the
whole check. The Warp Data it steps is small; the scratch was the two contact queries (MJX's JAX
collision, vmapped over the batch). check_warp now runs them QUERY_CHUNK grasps at a time. This
compiles the whole-check program of bench_sim's model (hand + pybullet_random/000 on a table,
elliptic cones) at each batch size and query chunk and reads XLA's plan for it
(`memory_analysis()`'s scratch), beside the bytes of the Warp Data (the program's arguments). Chunk 0
means the whole batch at once, the old program: the baseline, in the same run.

Nothing is stepped, and MuJoCo Warp builds its kernels at the first step, not here. So on a GPU
it says in a compile whether a batch fits the card, before a call is spent running it. The
numbers are XLA's plan for this backend: a CPU's differ from a GPU's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402
from bench_sim import loaded_hands, table_scene  # noqa: E402

from trojax.sim import build_sim, check_warp  # noqa: E402
from trojax.sim.build import SimOptions  # noqa: E402
from trojax.sim.closing import closing_signs  # noqa: E402


def planned(sim, signs, batch: int, chunk: int) -> dict[str, float]:
  """Bytes of one compiled whole check of `batch` grasps with the queries `chunk` at a time
  (0: all at once): XLA's scratch, and the Warp Data's (nearly all of the arguments)."""
  check_warp.QUERY_CHUNK = chunk or batch  # read when the program is traced, in compile()
  runner = check_warp.warp_runner(sim, signs)  # a new one: new functions, a new trace
  runner.compile(batch)
  m = runner.compiled[batch].memory_analysis()
  data = sum(x.nbytes for x in jax.tree.leaves(runner._data(batch)))
  return dict(scratch=m.temp_size_in_bytes, data=data)


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--hands", nargs="+", default=["allegro", "shadow"])
  p.add_argument("--batches", nargs="+", type=int, default=[256, 2048])
  p.add_argument("--query-chunks", nargs="+", type=int, default=[check_warp.QUERY_CHUNK, 0],
                 help="grasps a contact query runs at once; 0: the whole batch (the old program)")
  p.add_argument("--object", default="pybullet_random/000")
  p.add_argument("--out", type=Path, default=None, help="append the record here instead of docs/BENCHMARKS.md")
  args = p.parse_args(argv)
  if min(args.batches) < 1 or min(args.query_chunks) < 0:
    p.error(f"--batches must be >= 1 and --query-chunks >= 0, got {args.batches} and {args.query_chunks}")
  default_chunk = check_warp.QUERY_CHUNK
  opt = SimOptions(cone="elliptic", impratio=10.0, impl="warp")
  scene, object_name = table_scene(args.object)
  rows = []
  try:
    for name, hand, desc in loaded_hands(args.hands):
      sim = build_sim(hand, desc, scene, "force", opt)
      signs = closing_signs(hand)
      for b in args.batches:
        for chunk in args.query_chunks:
          r = planned(sim, signs, b, chunk)
          gb = lambda k: f"{r[k] / 2**30:.2f}"
          rows.append([name, b, chunk or f"{b} (all)", gb("data"), gb("scratch"),
                       f"{r['scratch'] / b / 1e3:,.0f}"])
          print(rows[-1], flush=True)
  finally:
    check_warp.QUERY_CHUNK = default_chunk
  text = benchlib.table(["hand", "grasps", "query chunk", "Warp Data GiB", "scratch GiB", "scratch KB a grasp"],
                        rows)
  note = (f"\n\n`python experiments/sim_memory.py --hands {' '.join(args.hands)} --batches "
          f"{' '.join(map(str, args.batches))} --query-chunks {' '.join(map(str, args.query_chunks))}`: "
          f"XLA's plan (memory_analysis) for the compiled whole force check on MuJoCo Warp, nothing run; "
          f"object {object_name} on a table, elliptic cones.")
  benchlib.record(f"Force-check memory, MuJoCo Warp ({benchlib.device_name()})", text + note, out=args.out)


if __name__ == "__main__":
  main()
