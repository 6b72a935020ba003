"""Training: `python -m trojax.train`, `train(cfg, out)`, checkpoints (supplementary C; issue 7).

One concept per module; this file only re-exports. See docs/ARCHITECTURE.md ("Training").
"""

from trojax.train.checkpoint import export, load_checkpoint
from trojax.train.config import TrainConfig, preset, presets
from trojax.train.data import BatchSource
from trojax.train.loop import TrainResult, train

__all__ = ["BatchSource", "TrainConfig", "TrainResult", "export", "load_checkpoint", "preset",
           "presets", "train"]
