"""The T(R,O) Graph++ diffusion model: patches, VQ-VAE, graph, denoiser, diffusion, presets.

One concept per module; this file only re-exports. See docs/ARCHITECTURE.md ("Model").
"""

from trojax.model import denoiser, diffusion, graph, nn, patches, representation, vqvae
from trojax.model.params import Params, init, shapes
from trojax.model.presets import ModelConfig, preset, presets

__all__ = ["ModelConfig", "Params", "denoiser", "diffusion", "graph", "init", "nn", "patches",
           "preset", "presets", "representation", "shapes", "vqvae"]
