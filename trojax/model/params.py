"""The model object: static config plus the VQ-VAE and denoiser parameter pytrees.

`init(preset, *, key)` makes an untrained one; `trojax.load_checkpoint` (training issue) returns
the same type. `Params` is a pytree whose only static field is the (hashable) config, so it can
be passed straight into `jax.jit` and a config change recompiles.
"""

from __future__ import annotations

import dataclasses

import jax

from trojax.model import denoiser, nn, vqvae
from trojax.model.presets import ModelConfig, preset as get_preset


@dataclasses.dataclass(frozen=True)
class Params:
  config: ModelConfig
  vqvae: dict  # {"object": ..., "env": ...}, frozen during diffusion training
  denoiser: dict

  def num_parameters(self) -> dict[str, int]:
    return {"denoiser": nn.count(self.denoiser), "vqvae": nn.count(self.vqvae)}


jax.tree_util.register_dataclass(Params, data_fields=["vqvae", "denoiser"], meta_fields=["config"])


def _config(preset: str | ModelConfig) -> ModelConfig:
  return preset if isinstance(preset, ModelConfig) else get_preset(preset)


def init(preset: str | ModelConfig, *, key) -> Params:
  """Untrained parameters for a preset name ('10M', '50M', '0.2B', '1B', 'tiny') or a config."""
  cfg = _config(preset)
  kd, ko, ke = jax.random.split(key, 3)
  return Params(cfg, {"object": vqvae.init(ko, cfg.object_vq), "env": vqvae.init(ke, cfg.env_vq)},
                denoiser.init(kd, cfg.denoiser))


def shapes(preset: str | ModelConfig) -> Params:
  """The parameters' shapes (jax.ShapeDtypeStruct leaves) without allocating them."""
  cfg = _config(preset)
  return jax.eval_shape(lambda k: init(cfg, key=k), jax.random.key(0))
