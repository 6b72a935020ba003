"""Models trojax trained itself and ships, loaded by name: `trojax.load_checkpoint("10M")`.

"10M": the 10M preset's Graph++ denoiser and VQ-VAE patch encoders, int8 export (11.5 MB;
trojax.train.checkpoint.export), step 15000 of an 18000-step run. Trained on 2026-12-22 on one
H100 by experiments/device/curve.sh (VQ-VAE 300 steps, then the denoiser at batch 48, cosine
decay over 18000 steps, 303 s) on the GPU dataset that experiments/device/gpu_data.tgz holds:
1095 power-grasp annotations of 4 library hands (allegro, barrett, schunk_svh, shadow) on 48
primitives of gpu[:50], of which the training split (data.held_out_fraction 0.1, by object hash)
took 1016 on 44 objects. Of that run's six checkpoints (every 3000 steps) it scored best on the
run's 4 held-out objects: its grasps retarget to about 1 mm, and 34 of 128 hold the clutter check
after relaxing (14 of 128 for the model shipped before it, 1 of 128 untrained); checkpoint by
checkpoint and hand by hand in docs/BENCHMARKS.md ("Held-out success against steps"). Chosen on
those same scenes, so its rate is an optimistic estimate. A first model: it knows four hands and
primitive objects, and was trained for minutes.
"""

from __future__ import annotations

from pathlib import Path

FOLDER = Path(__file__).parent
SHIPPED = ("10M",)


def path(name: str) -> Path | None:
  """The shipped checkpoint folder called `name`, or None when no model of that name ships."""
  return FOLDER / name if name in SHIPPED else None
