"""The XLA flags training runs with, set in XLA_FLAGS before JAX starts its backend.

XLA's GPU fusion autotuner compiles and times candidate kernels for the fusions of a program. On
the 10M denoiser's training step at batch 256 that compile did not end: past 3 minutes (H200,
2026-12-17) and past 170 s (H200, 2026-12-21), against 24-26 s with the autotuner off (H100 and
H200). At the recipe's batch of 48, turning it off cost 2% of the step (15.7 -> 16.0 ms, H100)
and 14 s more compile (docs/BENCHMARKS.md). So training turns it off unless XLA_FLAGS already
names the flag either way (`...=true` restores XLA's default). A GPU flag: CPU builds accept it
and ignore it.

XLA reads XLA_FLAGS once, when the first backend starts; a change after that has no effect, so
the command-line entry points call `use_training_flags` before their first JAX computation.
"""

from __future__ import annotations

import os
import warnings

FUSION_AUTOTUNER = "--xla_gpu_experimental_enable_fusion_autotuner"


def training_flags(xla_flags: str) -> str:
  """XLA_FLAGS's value `xla_flags` with the fusion autotuner off, unless it already names it."""
  if FUSION_AUTOTUNER in xla_flags:
    return xla_flags
  return f"{xla_flags} {FUSION_AUTOTUNER}=false".strip()


def use_training_flags(environ=os.environ) -> None:
  """Put `training_flags` into `environ["XLA_FLAGS"]`; warns when the backend has already started."""
  old = environ.get("XLA_FLAGS", "")
  environ["XLA_FLAGS"] = training_flags(old)
  if environ["XLA_FLAGS"] != old and _backend_started():
    warnings.warn(f"XLA_FLAGS set after JAX started its backend: {FUSION_AUTOTUNER}=false has no "
                  "effect in this process (set it in XLA_FLAGS before starting Python)", stacklevel=2)


def _backend_started() -> bool:
  try:
    from jax._src import xla_bridge  # private: unknown counts as not started
    return bool(xla_bridge.backends_are_initialized())
  except (ImportError, AttributeError):
    return False
