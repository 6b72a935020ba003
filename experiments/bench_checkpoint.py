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


def per_hand(ev, params, label: str) -> list[list[str]]:
  """One row per hand over its scenes: the evaluator's rates, recomputed from its checks."""
  import trojax
  import jax

  names = ev._hand_names()
  rows = {}
  for i, (scene, hand, _) in enumerate(ev.items):
    # ev.sampled's call, kept whole for the IK error; a non-finite sample counts as a failure.
    g = trojax.sample(params, scene, hand, num_grasps=ev.grasps, num_seeds=ev.ik_seeds,
                      key=jax.random.fold_in(ev.key, i))
    T, q = np.asarray(g.T_world_root, np.float64), np.asarray(g.q, np.float64)
    ok = np.all(np.isfinite(T), axis=(1, 2)) & np.all(np.isfinite(q), axis=1)
    T, q = T[ok], np.clip(q[ok], hand.lower, hand.upper)
    r = rows.setdefault(names[i], dict(scenes=0, ik=[], raw=0, relaxed=0, closed=0))
    r["scenes"] += 1
    r["ik"].append(np.asarray(g.ik_error))
    if not len(T):
      continue
    before = ev._reference(scene, hand, T, q)
    r["raw"] += int(np.asarray(before.success).sum())
    Tc, qc = ev.checked(scene, hand, T, q, reason=before.reason)
    r["relaxed"] += int(np.asarray(ev._check(scene, hand, Tc, qc).success).sum())
    r["closed"] += int(np.asarray(ev._reference(scene, hand, Tc, ev.closed(scene, hand, Tc, qc)).success).sum())
  if len(rows) > 1:
    every = list(rows.values())
    rows["all"] = dict(scenes=sum(r["scenes"] for r in every), ik=[x for r in every for x in r["ik"]],
                       **{k: sum(r[k] for r in every) for k in ("raw", "relaxed", "closed")})
  out = []
  for name, r in rows.items():
    n = r["scenes"] * ev.grasps
    ik = 1e3 * np.concatenate(r["ik"])
    out.append([name, label, str(r["scenes"]), f"{np.median(ik):.3g} / {np.percentile(ik, 90):.3g}",
                f"{r['raw']} of {n}", f"{r['relaxed']} of {n}", f"{r['closed']} of {n}"])
  return out


def main(argv=None) -> None:
  import trojax
  from trojax.train import checkpoint, config as config_lib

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
  cfg = config_lib.from_dict(config_lib.TrainConfig, meta["train_config"])
  data = cfg.data if a.data is None else dataclasses.replace(cfg.data, dir=a.data)
  if data.dir is None:
    raise SystemExit(f"{ckpt}: trained on the synthetic source; pass --data DIR")
  cfg = dataclasses.replace(cfg, data=data, eval=dataclasses.replace(
      cfg.eval, scenes=a.scenes, grasps=a.grasps, relax=True, close=True, data_reference=True))
  t = time.perf_counter()
  params = trojax.load_checkpoint(ckpt)
  ev = reference_evaluator(cfg)
  models = [("trained", params)] + ([("untrained", untrained(params.config, cfg.seed))] if a.baseline else [])
  rows = []
  for label, p_ in models:
    new = per_hand(ev, p_, label)
    rows += new
    for r in new:
      print(r, flush=True)
  data_rate = ev._data_success_rate()
  text = benchlib.table(["hand", "model", "held-out scenes", "IK error mm (median / p90)", "success as sampled",
                         "success relaxed (the evaluator's rate)", "fingers closed to contact"], rows)
  benchlib.record(f"A checkpoint on its held-out objects, by hand ({benchlib.device_name()})", text +
                  f"\n\nCheckpoint {Path(ckpt).name} (stage {meta.get('stage')}, step {meta.get('step')}); "
                  f"{len(ev.items)} held-out scenes x {a.grasps} grasps, the training evaluation's scenes, "
                  f"key and options, every check in C MuJoCo (clutter protocol). The held-out annotations' "
                  f"own rate (the first {len(ev.references)}, hands in turn): {data_rate:.3f}. "
                  f"{time.perf_counter() - t:.0f} s.")


if __name__ == "__main__":
  main()
