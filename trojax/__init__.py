"""trojax: JAX-native cross-embodiment dexterous grasping in cluttered scenes."""

from trojax.errors import TrojaxError

__all__ = ["TrojaxError"]
