"""Models trojax trained itself and ships, loaded by name: `trojax.load_checkpoint("10M")`.

"10M": the 10M preset's Graph++ denoiser and VQ-VAE patch encoders, int8 export (11.5 MB;
trojax.train.checkpoint.export), step 6023. Trained on 2026-12-21 on one H100 by
experiments/device/train.sh's recipe (VQ-VAE 300 steps, then the denoiser at batch 48, stopped
by a 170 s time limit) on the GPU dataset that experiments/device/gpu_data.tgz holds: 1095
power-grasp annotations of 4 library hands (allegro, barrett, schunk_svh, shadow) on 48
primitives of gpu[:50], of which the training split (data.held_out_fraction 0.1, by object hash)
took 1016 on 44 objects. On its 4 held-out objects its grasps retarget to about 2 mm, and 14 of
128 hold the clutter check after relaxing (1 of 128 untrained); hand by hand in
docs/BENCHMARKS.md ("The GPU dataset finished; the 10M model trained on it ships"). A first
model: it knows four hands and primitive objects, and was trained for minutes.
"""

from __future__ import annotations

from pathlib import Path

FOLDER = Path(__file__).parent
SHIPPED = ("10M",)


def path(name: str) -> Path | None:
  """The shipped checkpoint folder called `name`, or None when no model of that name ships."""
  return FOLDER / name if name in SHIPPED else None
