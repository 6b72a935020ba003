"""Stage 1's force check (trojax.data.floating.holds) over N processes, on a stage-1 file.

  python experiments/bench_holds.py runs/gpu/allegro/floating/allegro-power-000.npz [--workers 1 2 4]
                                    [--hand allegro] [--tile 10]

Stage 1 checks every grasp its PPO run saved in C MuJoCo, object by object (one small batch per
object); on the H100 machine that check took about as long as PPO itself (2026-12-15). `holds`
now runs every object's batch through one pool of processes. This times it per process count on
the grasps of one stage-1 file (its `object_ids`, `object_index`, `T_object_root`, `q`), the
first row (1 process) being the old one-process path, and checks that every count gives the same
verdicts. The hand defaults to the file name's first part. A stage-1 file keeps only the grasps
that held (1-2% of those saved, on the GPU run of 2026-12-15), so --tile K checks each K times to
time a batch of the size stage 1 checks (about 5,000 saved grasps per policy there).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402


def main(argv=None) -> int:
  from trojax.data.floating import holds
  from trojax.errors import TrojaxError
  from trojax.hand.library import load_hand

  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("file", type=Path, help="a stage-1 file: OUT/floating/<hand>-<type>-<k>.npz")
  p.add_argument("--hand", help="the hand (default: the file name up to its grasp type)")
  p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
  p.add_argument("--tile", type=int, default=1, help="check every grasp this many times (batch size)")
  p.add_argument("--out", type=Path, default=None, help="append the record here instead of docs/BENCHMARKS.md")
  a = p.parse_args(argv)
  try:
    with np.load(a.file) as z:
      ids, obj, T, q = (tuple(str(i) for i in z["object_ids"]), z["object_index"], z["T_object_root"], z["q"])
  except (OSError, KeyError, ValueError) as e:
    p.error(f"{a.file}: not a stage-1 file with object_ids, object_index, T_object_root, q ({e})")
  name = a.hand or a.file.stem.rsplit("-", 2)[0]
  if a.tile < 1:
    p.error(f"--tile: expected a positive count, got {a.tile}")
  obj, T, q = (np.tile(x, (a.tile,) + (1,) * (x.ndim - 1)) for x in (obj, T, q))
  try:
    hand = load_hand(name)
  except TrojaxError as e:
    p.error(f"--hand: {e}")
  rows, first = [], None
  for w in a.workers:
    t0 = time.perf_counter()
    ok = holds(hand, ids, obj, T, q, workers=w)
    s = time.perf_counter() - t0
    first = ok if first is None else first
    rows.append([w, len(q), len(set(obj.tolist())), f"{s:.1f}", len(q) / s, int(ok.sum()),
                 "yes" if np.array_equal(ok, first) else "NO"])
  text = (f"command: python experiments/bench_holds.py {' '.join(sys.argv[1:] if argv is None else argv)}\n\n"
          + benchlib.table(["processes", "grasps", "objects", "s", "grasps/s", "hold", "same verdicts"], rows)
          + "\n\nOne call each, spawning the processes included; 1 process is the path stage 1 took "
          "before (one batch per object, in this process).")
  benchlib.record(f"Stage-1 force check over processes ({name})", text, out=a.out)
  return 0 if all(r[-1] == "yes" for r in rows) else 1


if __name__ == "__main__":
  sys.exit(main())
