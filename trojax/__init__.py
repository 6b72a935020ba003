"""trojax: JAX-native cross-embodiment dexterous grasping in cluttered scenes."""

from trojax import se3
from trojax.errors import TrojaxError
from trojax.hand.library import list_hands, load_hand
from trojax.hand.model import HandModel, forward_kinematics

__all__ = ["HandModel", "TrojaxError", "forward_kinematics", "list_hands", "load_hand", "se3"]
