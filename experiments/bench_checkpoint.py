"""A trained checkpoint on its run's held-out objects, hand by hand, in C MuJoCo (no GPU needed).

  python experiments/bench_checkpoint.py --checkpoint RUN/diffusion|10M [--data DIR] [--scenes 8]
      [--grasps 16] [--baseline]

The training evaluation (trojax.train.evaluate.MJXEvaluator) compiles one MJX program per
scene, minutes on a CPU. This runs the same evaluation (its scenes, the hands in turn, its
sampling key, relaxing and closing) with each check in C MuJoCo under the same protocol and
options (trojax.sim.check.reference_check_grasps), which compiles nothing, and breaks the result
down by hand: IK error of the retargeted grasps, success as sampled, after relaxing (the
evaluator's headline rate), with the fingers closed to contact, and the held-out annotations'
own rate. Held out = the split the run itself used (train_config.data), so no scene was trained
on. --baseline adds the same rows for an untrained model of the same config (its initialisation
at the run's seed): what the evaluation gives a model that learnt nothing. Appends to
docs/BENCHMARKS.md (or TROJAX_BENCH_OUT).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402


def reference_evaluator(cfg):
  """An MJXEvaluator whose check runs in C MuJoCo: same scenes, samples and protocol."""
  from trojax.train.evaluate import MJXEvaluator

  class ReferenceEvaluator(MJXEvaluator):
    def _check(self, scene, hand, T, q):
      return self._reference(scene, hand, T, q)

  return ReferenceEvaluator(cfg)


def untrained(config, seed: int):
  """The initialisation of `config` (jitted: eager init compiles every op)."""
  import jax

  from trojax.model import params as model_params

  return jax.jit(lambda k: model_params.init(config, key=k))(jax.random.key(seed))


def per_hand(ev, label: str) -> list[list[str]]:
  """One row per hand (and one for all, with several) from the evaluator's last call."""
  names = ev._hand_names()
  rows: dict[str, dict] = {}
  for i in range(len(ev.items)):
    rows.setdefault(names[i], dict(scenes=0, ik=[], unrelaxed=0, success=0, closed=0))["scenes"] += 1
  for rec in ev.last:  # scenes with a finite sample
    r = rows[names[rec["item"]]]
    r["ik"].append(rec["ik_error"])
    for k in ("unrelaxed", "success", "closed"):
      r[k] += rec[k]
  if len(rows) > 1:
    every = list(rows.values())
    rows["all"] = {k: sum((r[k] for r in every), [] if k == "ik" else 0) for k in every[0]}
  out = []
  for name, r in rows.items():
    n = r["scenes"] * ev.grasps
    ik = 1e3 * np.concatenate(r["ik"]) if r["ik"] else np.full(1, np.nan)
    out.append([name, label, str(r["scenes"]), f"{np.median(ik):.3g} / {np.percentile(ik, 90):.3g}",
                f"{r['unrelaxed']} of {n}", f"{r['success']} of {n}", f"{r['closed']} of {n}"])
  return out


def main(argv=None) -> None:
  import trojax
  from bench_export import run_config
  from trojax.train import checkpoint

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--checkpoint", required=True, help="a run's stage folder, its checkpoints/, one checkpoint or an export")
  p.add_argument("--data", help="the dataset folder, if not where the run read it (train_config.data.dir)")
  p.add_argument("--scenes", type=int, default=8, help="held-out scenes (the hands in turn)")
  p.add_argument("--grasps", type=int, default=16, help="grasps sampled per scene")
  p.add_argument("--baseline", action="store_true", help="also evaluate an untrained model of the same config")
  a = p.parse_args(argv)
  for name in ("scenes", "grasps"):
    if getattr(a, name) < 1:
      raise SystemExit(f"--{name}: must be >= 1, got {getattr(a, name)}")
  ckpt, meta, _ = checkpoint.read(a.checkpoint)
  cfg = run_config(meta, a.data, "bench_checkpoint")
  cfg = dataclasses.replace(cfg, eval=dataclasses.replace(
      cfg.eval, scenes=a.scenes, grasps=a.grasps, relax=True, close=True, data_reference=True))
  t = time.perf_counter()
  params = trojax.load_checkpoint(ckpt)
  ev = reference_evaluator(cfg)
  models = [("trained", params)] + ([("untrained", untrained(params.config, cfg.seed))] if a.baseline else [])
  rows = []
  for label, p_ in models:
    ev(p_, int(meta.get("step", 0)))
    new = per_hand(ev, label)
    rows += new
    for r in new:
      print(r, flush=True)
  text = benchlib.table(["hand", "model", "held-out scenes", "IK error mm (median / p90)", "success as sampled",
                         "success relaxed (the evaluator's rate)", "fingers closed to contact"], rows)
  benchlib.record(f"A checkpoint on its held-out objects, by hand ({benchlib.device_name()})", text +
                  f"\n\nCheckpoint {Path(ckpt).name} (stage {meta.get('stage')}, step {meta.get('step')}); "
                  f"{len(ev.items)} held-out scenes x {a.grasps} grasps, the training evaluation's scenes, "
                  f"key and options, every check in C MuJoCo (clutter protocol). The held-out annotations' "
                  f"own rate (the first {len(ev.references)}, hands in turn): {ev.data_success_rate:.3f}. "
                  f"{time.perf_counter() - t:.0f} s.")


if __name__ == "__main__":
  main()
