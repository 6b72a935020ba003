"""Diffusion loss of a run's checkpoints on its training rows and on its held-out objects' rows.

  python experiments/loss_curve.py --checkpoints CKPT [CKPT ...] [--data DIR] [--batches 8] [--batch 16]

The training log's loss is the training rows' loss, averaged over steps as the weights move; this
evaluates every checkpoint on the same fixed batches with the same noise keys, from the split the
run itself used, so a falling training loss with a held-out loss that stops falling or rises shows
memorisation. One row per checkpoint, in step order. The checkpoints must share a train config's
data split (one run's, or a run and the one it continued). Appends to docs/BENCHMARKS.md (or
TROJAX_BENCH_OUT).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402


def main(argv=None) -> None:
  from tqdm import tqdm

  import trojax
  from bench_export import held_out_loss, run_config
  from trojax.train import checkpoint
  from trojax.train.data import split

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--checkpoints", nargs="+", required=True, help="checkpoints or exports of one run")
  p.add_argument("--data", help="the dataset folder, if not where the run read it (train_config.data.dir)")
  p.add_argument("--batches", type=int, default=8, help="batches per side")
  p.add_argument("--batch", type=int, default=16, help="rows per batch")
  a = p.parse_args(argv)
  for name in ("batches", "batch"):
    if getattr(a, name) < 1:
      raise SystemExit(f"--{name}: must be >= 1, got {getattr(a, name)}")
  # (label, (folder, meta, arrays)) by step; a label: a name as given ("10M"), a path by its last part.
  read = sorted(((c if "/" not in c else Path(c).name, checkpoint.read(c)) for c in a.checkpoints),
                key=lambda r: int(r[1][1].get("step", 0)))
  cfg = run_config(read[0][1][1], a.data, "loss_curve")
  views = split(cfg)
  fixed = []
  for view in views:  # the same rows for every checkpoint
    stream = view.batches(global_batch=a.batch, seed=cfg.data.seed)
    fixed.append([stream.next_batch() for _ in range(a.batches)])
  rows = []
  for label, (ckpt, meta, _) in tqdm(read, desc="checkpoints"):
    other = run_config(meta, a.data, "loss_curve")
    if (other.data, other.seed) != (cfg.data, cfg.seed):
      raise SystemExit(f"--checkpoints: {ckpt} has another data split or seed than {read[0][1][0]}")
    params = trojax.load_checkpoint(ckpt)
    losses = [held_out_loss(params, batches, cfg.seed) for batches in fixed]
    rows.append([str(meta.get("step")), label, f"{losses[0]:.4f}", f"{losses[1]:.4f}"])
    print(rows[-1], flush=True)
  text = benchlib.table(["step", "checkpoint", "training rows' loss", "held-out rows' loss"], rows)
  benchlib.record(f"Diffusion loss against steps ({benchlib.device_name()})", text +
                  f"\n\n{a.batches} batches of {a.batch} per side, the same rows and noise keys for every "
                  f"checkpoint; split: {len(views[0])} training and {len(views[1])} held-out annotations.")


if __name__ == "__main__":
  main()
