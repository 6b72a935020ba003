"""trojax: JAX-native cross-embodiment dexterous grasping in cluttered scenes."""

from trojax import se3
from trojax.errors import TrojaxError
from trojax.hand.library import list_hands, load_hand
from trojax.hand.model import HandModel, forward_kinematics
from trojax.scene.scene import Scene
from trojax.sample import Grasps, sample
from trojax.train.checkpoint import load_checkpoint

__all__ = ["Grasps", "HandModel", "Scene", "TrojaxError", "forward_kinematics", "list_hands",
           "load_checkpoint", "load_hand", "sample", "se3"]
