"""Data-generation throughput: the three-stage pipeline (trojax.data.generate) on one machine.

  python experiments/bench_data.py --out runs/gpu_data [generate's flags, e.g. --preset gpu
                                   --hand allegro,barrett --objects ID,ID,... --iterations 8]

Runs (or resumes) generation into --out, then prints and records (docs/BENCHMARKS.md, or
TROJAX_BENCH_OUT) annotations, per-stage counts and yields, stage times and annotations/hour,
and the mean difficulty terms. Wall time includes every MJX compile (one per PPO policy, per
object for the drops and per scene group for the clutter settling).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

if "--xla_cpu_enable_concurrency_optimized_scheduler" not in os.environ.get("XLA_FLAGS", ""):
  os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                             " --xla_cpu_enable_concurrency_optimized_scheduler=false").strip()

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402


def main(argv=None) -> int:
  from trojax.data import generate as gen
  from trojax.data import load
  from trojax.errors import TrojaxError

  argv = list(sys.argv[1:] if argv is None else argv)
  try:
    rc = gen.main(argv)
  except KeyboardInterrupt:  # stopped from outside (e.g. `timeout -s INT`): record what finished
    rc = 130
  out = Path(argv[argv.index("--out") + 1])
  if not (out / "summary.json").exists():  # failed before its first unit: nothing to record
    print(f"no {out / 'summary.json'}: the run stopped before its first unit (its log says why)")
    return rc or 1
  s = __import__("json").loads((out / "summary.json").read_text())
  try:
    ds = load(out, partial=True)
  except TrojaxError as e:  # e.g. every worker stopped before writing a shard
    print(f"no dataset to read yet: {e}")
    ds = ()
  c = ds.columns if len(ds) else {}
  means = {k: float(np.mean(c[k])) for k in ("D_obj", "D_env", "D_avg")} if len(ds) else {}
  hands = sorted(set(ds.hands)) if len(ds) else []
  objects = len(set(ds.objects)) if len(ds) else 0
  summed = f" (summed over {s['workers']} workers)" if "workers" in s else ""
  rows = [["annotations", s["annotations"]], ["units done", f"{s['units_done']}/{s['units']}"], ["hands with data", len(hands)], ["objects with data", objects],
          ["stage 1 s" + summed, f"{s['time_s']['stage1_s']:.0f}"],
          ["stages 2-3 s" + summed, f"{s['time_s']['stages23_s']:.0f}"],
          ["annotations made in this call", s["annotations_this_run"]],
          ["annotations/hour (this call)", f"{s['annotations_per_hour']:.0f}"]]
  if "wall_s" in s["time_s"]:
    rows.insert(4, ["wall s", f"{s['time_s']['wall_s']:.0f}"])
  rows += [[f"stage {k}", v] for k, v in s["stages"].items()]
  rows += [[f"yield {k}", f"{v:.1%}"] for k, v in s["yields"].items()]
  rows += [[f"mean {k}", f"{v:.3f}"] for k, v in means.items()]
  text = (f"command: python experiments/bench_data.py {' '.join(argv)}; hands: {', '.join(s['hands'])}\n\n"
          + benchlib.table(["quantity", "value"], rows))
  benchlib.record("data generation (trojax.data.generate)", text)
  return rc


if __name__ == "__main__":
  sys.exit(main())
