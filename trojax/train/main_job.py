"""The main job on the embedded default: `python -m trojax.train --preset tiny` (no --data).

End to end on a CPU in minutes, every stage real and small:
  1. data: trojax.data.generate's tiny preset into OUT/data (PPO floating grasps of procedural:1
     on six primitives, tabletop filtering, cluttered scenes, difficulty);
  2. the VQ-VAE patch encoder on the dataset's clouds (OUT/vqvae);
  3. the tiny denoiser on the dataset's grasps, VQ-VAE frozen (OUT/diffusion);
  4. grasps sampled (trojax.sample + IK) in a held-out scene of a held-out object (HELD_OUT, never
     trained on), relaxed, checked in MJX with the clutter protocol; success rate and diversity
     printed, with the rates as sampled and closed to contact (trojax.train.evaluate); pictures
     (trojax.train.report): OUT/training.png (loss curves), OUT/held_out_0.glb and .png.
A tiny run shows the pipeline working end to end and how fast each stage is on this machine; its
success rate is whatever up to 300 steps on about ten grasps give (8 of 16 on 2026-12-21, where
relaxing every grasp, as until then, gave 0 of 16).
What a GPU run is for: the gpu data preset and the 10M model (README).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

from trojax.train.log import jsonable

# One held-out object: the tiny preset keeps about ten annotations (only grasps that pass the
# checks), and a second held-out object would leave the denoiser a handful to train on.
HELD_OUT = ("sphere:0.038",)
VQ_STEPS = 100
DM_STEPS = 300
# The job's wall-clock aim (the issue: at most 10 minutes on a fresh CPU machine) and what the
# evaluation's check takes once compiled (64 s on 2 cores, 2026-12-17). The denoiser trains up to
# DM_STEPS steps, and stops early once the job has used BUDGET_S - EVAL_S and the evaluation's
# compile is done: until then the evaluation could not start anyway. Where the data stage and
# that compile alone take longer (this machine at its slowest), the job still passes BUDGET_S.
BUDGET_S = 570.0
EVAL_S = 75.0


def _compilation_cache() -> None:
  """XLA's persistent compilation cache under the trojax cache, so a second run of the main job
  can reuse compiled programs (MJX and PPO programs take tens of seconds each on a CPU). One folder
  serves every CPU: jax's key holds the host's topology, which on a CPU names its target and
  instruction-set features (jax 0.9.2, 2026-12-21), so another CPU misses rather than loading."""
  import os

  import jax

  if jax.config.jax_compilation_cache_dir is None:
    root = os.environ.get("TROJAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "trojax"))
    jax.config.update("jax_compilation_cache_dir", os.path.join(root, "xla"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)


def _sampler_warm(ev_cfg):
  """-> a function that compiles the evaluation's sampler (trojax.sample + IK for the tiny data's
  hand, untrained parameters of the model's shapes) on a stand-in scene: the program depends on
  shapes only, so the data stage's warm-up thread can compile it before the held-out scene exists
  and the evaluation's own warm-up (MJXEvaluator.start_warm) finds it compiled."""
  def warm():
    import trojax
    from trojax.data.generate import PRESETS
    from trojax.data.objects import scene_object
    from trojax.data.schema import hand_model
    from trojax.model import init
    from trojax.scene.scene import Scene

    import jax
    import numpy as np

    (hand_name,) = PRESETS["tiny"].hands
    T = np.eye(4)
    T[2, 3] = 0.05
    scene = Scene.make(scene_object(HELD_OUT[0]), T, env="table")
    params = init(ev_cfg.model_config(), key=jax.random.key(0))
    trojax.sample(params, scene, hand_model(hand_name), num_grasps=ev_cfg.eval.grasps,
                  num_seeds=ev_cfg.eval.ik_seeds, key=jax.random.key(0))
  return warm


def summary_line(metrics: dict, times: dict) -> str:
  """The main job's closing line: success rate, diversity, why grasps failed, stage times."""
  div = metrics["diversity"]
  div = (f"diversity {div:.3g}" if math.isfinite(div)
         else "diversity n/a (no scene had two successful grasps)")
  fails = [f"{k[len('fail_'):]} {v}" for k, v in metrics.items() if k.startswith("fail_")]
  extra = [f"{label}: {metrics[k]:.1%}" for k, label in
           [("unrelaxed_success_rate", "as sampled, before relaxing"),
            ("closed_success_rate", "its fingers closed to contact")] if k in metrics]
  raw = f" ({'; '.join(extra)})" if extra else ""
  return (f"held-out success rate {metrics['success_rate']:.1%} over {metrics['grasps']} grasps{raw}, "
          f"{div}" + (f"; failed: {', '.join(fails)}" if fails else "")
          + f" (the held-out data's own grasps: {metrics['data_success_rate']:.1%}); "
          + ", ".join(f"{k} {v:.0f} s" for k, v in times.items()))


def run(out, *, progress: bool = True) -> dict:
  from trojax.data.generate import PRESETS, _print_summary, generate

  _compilation_cache()
  import jax

  from trojax.model import init
  from trojax.train import config as config_lib
  from trojax.train.evaluate import MJXEvaluator
  from trojax.train.loop import train
  from trojax.train.report import held_out_pictures, loss_curves

  out = Path(out)
  times = {}
  t0 = time.perf_counter()
  deadline = t0 + BUDGET_S - EVAL_S
  base = config_lib.preset("tiny")
  data = dataclasses.replace(base.data, dir=str(out / "data"), held_out=HELD_OUT)
  no_eval = dataclasses.replace(base.eval, every=0)
  # One scene of 16 grasps, not two of 8: on a CPU about 105 s of a scene's check is MJX's
  # compile, one per scene (docs/BENCHMARKS.md, 2026-12-17), and the grasps cost ~4 s each. The
  # evaluator compiles it in a thread while the two models train, so the compile overlaps
  # training instead of following it; the sampler, which needs no scene, compiles earlier still,
  # in the data stage's warm-up thread during stage 1.
  ev_cfg = dataclasses.replace(base, stage="diffusion", data=data,
                               eval=dataclasses.replace(base.eval, kind="mjx", scenes=1, grasps=16))
  print(f"[1/4] dataset: the data pipeline's tiny preset -> {out / 'data'}")
  summary = generate(PRESETS["tiny"], out / "data", progress=progress, warm=_sampler_warm(ev_cfg))
  _print_summary(summary)
  times["data_s"] = time.perf_counter() - t0
  evaluator = MJXEvaluator(ev_cfg)
  evaluator.start_warm(init(ev_cfg.model_config(), key=jax.random.key(0)))
  t0 = time.perf_counter()
  print(f"[2/4] VQ-VAE patch encoder, {VQ_STEPS} steps -> {out / 'vqvae'}")
  vq_cfg = dataclasses.replace(base, stage="vqvae", steps=VQ_STEPS, data=data, eval=no_eval)
  vq = train(vq_cfg, out / "vqvae", resume=(out / "vqvae" / "checkpoints").exists())
  times["vqvae_s"] = time.perf_counter() - t0
  t0 = time.perf_counter()
  print(f"[3/4] denoiser, up to {DM_STEPS} steps (fewer where the job would pass {BUDGET_S / 60:.1f} "
        f"min), VQ-VAE frozen -> {out / 'diffusion'}")
  dm_cfg = dataclasses.replace(base, stage="diffusion", steps=DM_STEPS, data=data, eval=no_eval,
                               init=str(vq.checkpoint))
  stop = lambda: time.perf_counter() > deadline and evaluator.ready()
  dm = train(dm_cfg, out / "diffusion", resume=(out / "diffusion" / "checkpoints").exists(), stop=stop)
  times["diffusion_s"] = time.perf_counter() - t0
  if dm.step < DM_STEPS:
    print(f"denoiser stopped at step {dm.step} of {DM_STEPS} to stay within {BUDGET_S / 60:.1f} min; "
          f"running the same command again continues it")
  t0 = time.perf_counter()
  print(f"[4/4] sampling {ev_cfg.eval.grasps} grasps in a held-out scene ({', '.join(HELD_OUT)}), "
        "MJX clutter check")
  metrics = evaluator(dm.params, dm.step)
  times["eval_s"] = time.perf_counter() - t0
  # No held-out pictures when every sample was non-finite (nothing was checked).
  pictures = [loss_curves({"VQ-VAE patch encoder": out / "vqvae", "denoiser": out / "diffusion"},
                          out / "training.png")]
  pictures += held_out_pictures(evaluator, out) if evaluator.last else []
  result = {"annotations": summary["annotations"], "eval": metrics, "time_s": times,
            "denoiser_steps": dm.step, "checkpoint": str(dm.checkpoint),
            "pictures": [str(p) for p in pictures]}
  # Strict JSON: a NaN diversity (no scene with two successes) is written as null.
  (out / "main_job.json").write_text(json.dumps(jsonable(result), indent=1))
  print("\n" + summary_line(metrics, times))
  print(f"checkpoint: {dm.checkpoint} (trojax.load_checkpoint); summary: {out / 'main_job.json'}")
  print(f"pictures: {', '.join(p.name for p in pictures)} in {out} (loss curves; the held-out "
        "scene with every checked grasp as GLB, and grasps around the target as PNG)")
  return result
