"""Model sizes of supplementary Table 2 (10M, 50M, 0.2B, 1B) and a CPU-sized `tiny`.

| preset | layers | heads | node dim | edge dim | output layers   |
|--------|--------|-------|----------|----------|-----------------|
| 10M    | 4      | 4     | 256      | 256      | [128, 64]       |
| 50M    | 8      | 6     | 384      | 384      | [256, 128]      |
| 0.2B   | 8      | 12    | 768      | 768      | [512, 256, 128] |
| 1B     | 12     | 24    | 1536     | 1536     | [512, 256, 128] |

What Table 2 leaves open is fixed once for all presets: FFN ratio 3.5, adaLN-zero time
conditioning, two output heads of the listed widths, head width 64 (it is dim / heads in every row).
The resulting denoiser sizes are within 10% of the nominal ones (tests/test_model.py).
"""

from __future__ import annotations

import dataclasses

from trojax.errors import TrojaxError
from trojax.model.denoiser import DenoiserConfig
from trojax.model.diffusion import DiffusionConfig
from trojax.model.patches import PatchConfig
from trojax.model.vqvae import VQConfig


@dataclasses.dataclass(frozen=True)
class ModelConfig:
  """Everything static about a model; hashable, so it is part of every jit cache key."""

  name: str
  denoiser: DenoiserConfig
  diffusion: DiffusionConfig = DiffusionConfig()
  patches: PatchConfig = PatchConfig()
  object_vq: VQConfig = VQConfig(points=PatchConfig.object_k)
  env_vq: VQConfig = VQConfig(points=PatchConfig.env_k)

  def __post_init__(self):
    if self.object_vq.points != self.patches.object_k or self.env_vq.points != self.patches.env_k:
      raise TrojaxError(f"model {self.name!r}: VQ-VAE points per patch ({self.object_vq.points}, "
                        f"{self.env_vq.points}) must match the patch sizes ({self.patches.object_k}, "
                        f"{self.patches.env_k})")
    if self.object_vq.token_dim != self.denoiser.token_dim or self.env_vq.token_dim != self.denoiser.token_dim:
      raise TrojaxError(f"model {self.name!r}: VQ-VAE token width must equal denoiser.token_dim")


NOMINAL = {"10M": 10e6, "50M": 50e6, "0.2B": 200e6, "1B": 1e9}  # denoiser parameters


def presets() -> dict[str, ModelConfig]:
  """Name -> ModelConfig for Table 2's sizes and `tiny` (tests and the CPU main job)."""
  table = {
      "10M": DenoiserConfig(layers=4, heads=4, dim=256, edge_dim=256, out_dims=(128, 64)),
      "50M": DenoiserConfig(layers=8, heads=6, dim=384, edge_dim=384, out_dims=(256, 128)),
      "0.2B": DenoiserConfig(layers=8, heads=12, dim=768, edge_dim=768, out_dims=(512, 256, 128)),
      "1B": DenoiserConfig(layers=12, heads=24, dim=1536, edge_dim=1536, out_dims=(512, 256, 128)),
      "tiny": DenoiserConfig(layers=2, heads=2, dim=64, edge_dim=64, out_dims=(64, 32),
                             link_embed_dim=64, dtype="float32"),
  }
  out = {name: ModelConfig(name, d) for name, d in table.items()}
  tiny_vq = dict(codebook_size=64, point_mlp=(32, 64), encoder_head=(64,), decoder=(64,))
  out["tiny"] = dataclasses.replace(
      out["tiny"], object_vq=VQConfig(points=PatchConfig.object_k, **tiny_vq),
      env_vq=VQConfig(points=PatchConfig.env_k, **tiny_vq))
  return out


def preset(name: str) -> ModelConfig:
  table = presets()
  if name not in table:
    raise TrojaxError(f"unknown model preset {name!r}; presets are {', '.join(table)}")
  return table[name]
