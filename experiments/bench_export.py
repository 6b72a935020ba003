"""What an exported checkpoint's dtype costs: held-out loss, sampled grasps and their check.

  python experiments/bench_export.py --checkpoint RUN/diffusion [--data DIR] [--batches 8]
      [--batch 16] [--scenes 4] [--grasps 16]

Issue 7: the 10M preset ships as int8 (11.5 MB; 22.4 MB in bfloat16 is over the 16-MB limit).
This measures what that costs against the float32 export of the same training checkpoint, in one
run: bytes on disk; the diffusion loss on held-out batches (the same batches and noise keys for
every dtype); grasps sampled with `trojax.sample` on held-out scenes with the same key, and how far
their denoised link positions and joint values move from the float32 export's; and the share of
those grasps that pass the clutter protocol in C MuJoCo (trojax.sim.check.reference_check_grasps,
the options of the training evaluation). Held out = the split the run itself used
(train_config.data), so no scene was trained on. Appends to docs/BENCHMARKS.md (or TROJAX_BENCH_OUT).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402


def run_config(meta: dict, data_dir: str | None, who: str):
  """A checkpoint's TrainConfig, reading its dataset from `data_dir` when given."""
  from trojax.errors import TrojaxError
  from trojax.train import config as config_lib

  cfg = config_lib.from_dict(config_lib.TrainConfig, meta["train_config"])
  if data_dir is not None:
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, dir=data_dir))
  if cfg.data.dir is None:
    raise TrojaxError(f"{who}: the checkpoint was trained on the synthetic source; pass --data DIR")
  return cfg


def _held_out(meta: dict, data_dir: str | None):
  """The run's own held-out view of its dataset -> (TrainConfig, held-out Dataset)."""
  from trojax.errors import TrojaxError
  from trojax.train.data import split

  cfg = run_config(meta, data_dir, "bench_export")
  _, held = split(cfg)
  if len(held) == 0:
    raise TrojaxError(f"bench_export: no held-out annotations in {cfg.data.dir}")
  return cfg, held


@jax.jit
def _loss(params, batch, key):
  from trojax.train.step import diffusion_loss

  return diffusion_loss(params.denoiser, params, batch, key)[0]


def held_out_loss(params, batches: list[dict], seed: int) -> float:
  """Mean diffusion loss over the batches, noise keys fixed by (seed, batch index); one compile
  for every export (same shapes)."""
  return float(np.mean([_loss(params, b, jax.random.key(seed + i)) for i, b in enumerate(batches)]))


def sampled(params, items, grasps: int, key) -> list:
  import trojax

  return [trojax.sample(params, scene, hand, num_grasps=grasps, key=jax.random.fold_in(key, i))
          for i, (scene, hand) in enumerate(items)]


def clutter_success(items, samples) -> float:
  from trojax.sim.check import reference_check_grasps
  from trojax.train.evaluate import _eval_sim

  ok = []
  for (scene, hand), g in zip(items, samples):
    T, q = np.asarray(g.T_world_root, np.float64), np.asarray(g.q, np.float64)
    fin = np.all(np.isfinite(T), axis=(1, 2)) & np.all(np.isfinite(q), axis=1)
    s = np.zeros(len(T), bool)
    if fin.any():
      rep = reference_check_grasps(hand, scene, T[fin], np.clip(q[fin], hand.lower, hand.upper),
                                   protocol="clutter", options=_eval_sim())
      s[fin] = np.asarray(rep.success)
    ok.append(s)
  return float(np.mean(np.concatenate(ok)))


def drift(ref: list, other: list) -> tuple[float, float, float]:
  """-> (median and max link-position change over graph links in mm, median over grasps of the
  largest joint change in rad)."""
  dp, dq = [], []
  for a, b in zip(ref, other):
    m = np.asarray(a.target_mask)
    pa, pb = np.asarray(a.T_world_link)[:, m, :3, 3], np.asarray(b.T_world_link)[:, m, :3, 3]
    dp.append(np.linalg.norm(pa - pb, axis=-1).ravel())
    dq.append(np.abs(np.asarray(a.q) - np.asarray(b.q)).max(axis=1))
  dp, dq = np.concatenate(dp), np.concatenate(dq)
  return 1e3 * float(np.median(dp)), 1e3 * float(dp.max()), float(np.median(dq))


def main(argv=None) -> None:
  import trojax
  from trojax.train import checkpoint
  from trojax.train.evaluate import first_scenes

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--checkpoint", required=True, help="a training run's stage folder, its checkpoints/ or one checkpoint")
  p.add_argument("--data", help="the dataset folder, if not where the run read it (train_config.data.dir)")
  p.add_argument("--batches", type=int, default=8, help="held-out loss batches")
  p.add_argument("--batch", type=int, default=16, help="rows per held-out loss batch")
  p.add_argument("--scenes", type=int, default=4, help="held-out scenes to sample in")
  p.add_argument("--grasps", type=int, default=16, help="grasps sampled per scene")
  args = p.parse_args(argv)
  for name in ("batches", "batch", "scenes", "grasps"):
    if getattr(args, name) < 1:
      raise SystemExit(f"--{name}: must be >= 1, got {getattr(args, name)}")

  # float32 first: the reference the others are compared with.
  dtypes = ("float32",) + tuple(d for d in checkpoint.EXPORT_DTYPES if d != "float32")
  rows, ref = [], None
  with tempfile.TemporaryDirectory(prefix="trojax-export-") as tmp:
    exports = {d: checkpoint.export(args.checkpoint, Path(tmp) / d, dtype=d) for d in dtypes}
    _, meta, _ = checkpoint.read(exports["float32"])  # the export keeps the run's configs and step
    cfg, held = _held_out(meta, args.data)
    stream = held.batches(global_batch=args.batch, seed=cfg.data.seed)
    batches = [stream.next_batch() for _ in range(args.batches)]
    items = [(a.scene(), a.hand_model()) for a in first_scenes(held, args.scenes)]
    key = jax.random.key(cfg.seed + 2)
    for dtype, out in exports.items():
      size = sum(f.stat().st_size for f in out.iterdir())
      params = trojax.load_checkpoint(out)
      loss = held_out_loss(params, batches, cfg.seed)
      samples = sampled(params, items, args.grasps, key)
      ref = samples if ref is None else ref
      dp_med, dp_max, dq_med = drift(ref, samples)
      ik = float(np.median(np.concatenate([np.asarray(g.ik_error) for g in samples])))
      rows.append([dtype, f"{size:,}", f"{loss:.4f}", f"{dp_med:.3g}", f"{dp_max:.3g}", f"{dq_med:.3g}",
                   f"{1e3 * ik:.3g}", f"{clutter_success(items, samples):.3f}"])
      print(rows[-1], flush=True)
  n = len(held)
  text = benchlib.table(["export", "bytes", "held-out loss", "link moved mm (median)", "link moved mm (max)",
                         "largest joint change rad (median)", "IK error mm (median)", "clutter success (C MuJoCo)"], rows)
  benchlib.record(f"Export dtypes against float32 ({benchlib.device_name()})", text +
                  f"\n\nCheckpoint step {meta['step']} ({meta['model_config'].get('denoiser', {}).get('dim', '?')}-wide "
                  f"denoiser); held-out loss over {args.batches} batches of {args.batch} from {n} held-out "
                  f"annotations, the same noise keys for every export; {len(items)} held-out scenes x "
                  f"{args.grasps} grasps sampled with one key; 'moved' is against the float32 export's "
                  "samples (graph links, denoised targets); clutter check with the training evaluation's options.")


if __name__ == "__main__":
  main()
