"""Pictures of a training run: loss curves (PNG) and the held-out grasps an evaluation checked.

* `loss_curves(runs, path)`: each run folder's `log.jsonl` train lines, loss against step, one
  panel per run (the main job's VQ-VAE and denoiser), log-scaled.
* `held_out_pictures(evaluator, out)`: what `MJXEvaluator` checked in its latest call, per scene:
  a GLB of the whole scene (target, obstacles, environment) with every checked grasp's hand, each
  node named by grasp number and outcome, and a PNG of up to `panels` grasps around the target,
  successes first, each captioned with its clutter-protocol outcome.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from trojax.errors import TrojaxError


def train_curve(run) -> tuple[np.ndarray, np.ndarray]:
  """A run folder's (steps (N,), losses (N,)) from the train lines of its log.jsonl."""
  path = Path(run) / "log.jsonl"
  if not path.is_file():
    raise TrojaxError(f"{path}: no training log (a folder `python -m trojax.train --out` wrote)")
  rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
  rows = [r for r in rows if r.get("kind") == "train"]
  return np.array([r["step"] for r in rows]), np.array([r["loss"] for r in rows], np.float64)


def loss_curves(runs: dict, path) -> Path:
  """runs {title: run folder} -> a PNG with each run's loss against step."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  from trojax.files import atomic_write

  curves = {title: train_curve(run) for title, run in runs.items()}
  fig, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 3.6), squeeze=False)
  for ax, (title, (steps, loss)) in zip(axes[0], curves.items()):
    ax.plot(steps, loss, marker=".")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss (mean over the log interval)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
  fig.tight_layout()
  out = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
  plt.close(fig)
  return out


def _description(evaluator, item: int):
  from trojax.data.schema import hand_description

  return hand_description(*evaluator.hands[item])[0]


def _hand_meshes(hand, desc, T_world_root, q, prefix: str) -> list:
  from trojax import viz

  meshes = viz.posed_hand_meshes(hand, desc, T_world_root, q)
  for m in meshes:
    m.metadata["name"] = f"{prefix}/{m.metadata['name']}"
  return meshes


def held_out_pictures(evaluator, out, *, panels: int = 8) -> list[Path]:
  """GLB + PNG per scene of `evaluator.last` (an MJXEvaluator after a call) -> the files written,
  `out/held_out_{k}.glb` and `.png`."""
  from trojax import viz
  from trojax.sim.check import REASONS

  if not evaluator.last:
    raise TrojaxError("held_out_pictures: the evaluator has checked nothing yet (call it first)")
  files = []
  for k, rec in enumerate(evaluator.last):
    scene, hand, target = evaluator.items[rec["item"]]
    desc = _description(evaluator, rec["item"])
    T, q = rec["T_world_root"], rec["q"]
    names = [REASONS[int(r)] for r in rec["reason"]]
    world = viz.world_meshes(scene)  # no arm proxy: it would follow one grasp's palm
    hands = [_hand_meshes(hand, desc, T[g], q[g], f"grasp{g:02d}_{names[g]}") for g in range(len(T))]
    files.append(viz.save_glb(world + [m for h in hands for m in h], Path(out) / f"held_out_{k}.glb"))
    target_mesh = world[:1]  # world_meshes puts the target first
    order = sorted(range(len(T)), key=lambda g: (names[g] != "success", g))[:panels]
    ok = names.count("success")
    files.append(viz.save_png_panels(
        [(target_mesh + hands[g], f"grasp {g}: {names[g]}") for g in order],
        Path(out) / f"held_out_{k}.png", max_faces=6000,
        title=f"{hand.name}, held-out {target}: {ok} of {len(T)} checked grasps succeed (clutter protocol)"))
  return files
