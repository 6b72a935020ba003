"""Named hands (real descriptions from registry wheels, see assets.py) and `load_hand`.

Every hand is a floating wrist. Each library hand records where its canonical palm frame lies
and its open rest pose. The canonical palm frame, for every hand: origin at the palm centre on
the grasping face; +z the palm normal, pointing out of the grasping face (toward an object in a
grasp); +x from the wrist toward the middle finger's base; y = z × x.

`load_hand` accepts a library name, `procedural:SEED` (a generated hand, no download), or a path
to any URDF or MJCF file (root link as written, palm frame = root frame, rest = nearest to 0).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np

from trojax.errors import TrojaxError
from trojax.hand.description import HandDescription, read_description
from trojax.hand.model import HandModel, build_hand


@dataclasses.dataclass(frozen=True)
class LibraryHand:
  name: str
  asset: str  # catalogue name in trojax.assets
  fingers: int
  root: str | None  # the link kept as the floating wrist; links above it are dropped
  palm_link: str  # the link the palm frame is given in
  palm_origin: tuple[float, float, float]  # palm centre on the grasping face, in palm_link
  palm_x: tuple[float, float, float]  # toward the middle finger, in palm_link
  palm_z: tuple[float, float, float]  # palm normal out of the grasping face, in palm_link
  rest: tuple[tuple[str, float], ...] = ()  # open pose; other joints at the value nearest 0
  dropped: str = ""  # what of the description is not part of the hand, and why
  licence: str = ""


# Filled from the descriptions themselves (docs/HANDS.md shows each in its rest pose).
LIBRARY: dict[str, LibraryHand] = {}


def _register(*hands: LibraryHand) -> None:
  for h in hands:
    LIBRARY[h.name] = h


def list_hands() -> list[str]:
  """Names `load_hand` accepts besides paths and `procedural:SEED`."""
  return sorted(LIBRARY)


def palm_transform(origin, x, z) -> np.ndarray:
  """(4,4) frame with the given origin, x and (orthogonalised) z axes."""
  x = np.asarray(x, dtype=np.float64)
  x = x / np.linalg.norm(x)
  z = np.asarray(z, dtype=np.float64)
  z = z - np.dot(z, x) * x
  z = z / np.linalg.norm(z)
  T = np.eye(4)
  T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, origin
  return T


def load_description(name_or_path: str | Path) -> tuple[HandDescription, dict, np.ndarray]:
  """(description, rest pose, T_root_palm) for a library name, `procedural:SEED` or a file."""
  key = str(name_or_path)
  if key.startswith("procedural:"):
    return _procedural(key)
  if key in LIBRARY:
    return _library(LIBRARY[key])
  path = Path(key).expanduser()
  if not path.exists():
    raise TrojaxError(f"hand {key!r} is neither a library hand ({', '.join(list_hands())}), "
                      f"'procedural:SEED', nor an existing URDF/MJCF file")
  return read_description(path), {}, np.eye(4)


def _procedural(key: str):
  from trojax import assets
  from trojax.hand import procedural

  try:
    seed = int(key.split(":", 1)[1])
  except ValueError:
    raise TrojaxError(f"hand {key!r}: expected 'procedural:SEED' with an integer seed") from None
  # The generator version is in the path: a changed generator must not serve stale hands.
  path = assets.cache_dir() / "procedural" / f"v{procedural.GENERATOR_VERSION}" / f"procedural_{seed}.urdf"
  if not path.exists():
    procedural.write_procedural_hand(seed, path)
  return read_description(path), procedural.procedural_rest(seed), np.eye(4)


def _library(h: LibraryHand):
  from trojax import assets
  from trojax.hand.model import jit_forward_kinematics

  root_dir = assets.fetch(h.asset)
  desc = read_description(root_dir / assets.asset(h.asset).entry, root=h.root, name=h.name)
  rest = dict(h.rest)
  hand = build_hand(desc, rest=rest)
  T_root_link = np.asarray(jit_forward_kinematics(hand, np.eye(4), hand.rest.astype(np.float32)), np.float64)
  T_root_palm = T_root_link[hand.link_names.index(h.palm_link)] @ palm_transform(
      h.palm_origin, h.palm_x, h.palm_z)
  return desc, rest, T_root_palm


@functools.lru_cache(maxsize=64)
def load_hand(name_or_path: str | Path, *, max_links: int = 25) -> HandModel:
  """A HandModel with its graph features; cached, since models are immutable."""
  from trojax.hand.features import link_features

  desc, rest, T_root_palm = load_description(name_or_path)
  hand = build_hand(desc, rest=rest, T_root_palm=T_root_palm)
  return dataclasses.replace(hand, features=link_features(desc, hand, max_links=max_links))


# Palm frames and rest poses measured from each description (fingers' direction, palm normal and
# palm-face centre in the palm link's own axes); see docs/HANDS.md.
_register(
    LibraryHand("allegro", "allegro", 4, "base_link", "base_link", (0.0113, 0.0, -0.047),
                (0, 0, 1), (1, 0, 0), (("joint_12.0", 0.28),),
                "nothing: the empty `palm` and `wrist` frames below the base stay as frames",
                "BSD-2-Clause"),
    LibraryHand("allegro_left", "allegro_left", 4, "base_link", "base_link", (0.0113, 0.0, -0.047),
                (0, 0, 1), (1, 0, 0), (("joint_12.0", 0.28),), "as allegro", "BSD-2-Clause"),
    LibraryHand("allegro_mjcf", "allegro_mjcf", 4, "palm", "palm", (0.0113, 0.0, -0.048),
                (0, 0, 1), (1, 0, 0), (("thj0", 0.28),), "the root's free joint (the wrist floats anyway)",
                "BSD-2-Clause"),
    LibraryHand("ability", "ability", 5, "thumb_base", "thumb_base", (-0.020, 0.0085, -0.020),
                (0, 0, -1), (0, 1, 0), (), "the empty `base_link` and the wrist adapter `base` above the palm",
                "Apache-2.0"),
    LibraryHand("inspire", "inspire", 5, "right_hand_hand_base_link", "right_hand_hand_base_link",
                (0.0, 0.050, 0.0173), (0, 1, 0), (0, 0, 1), (),
                "the wrist mount and wrist link with their two wrist joints", "CC-BY-NC-SA-4.0"),
    LibraryHand("dclaw", "dclaw", 3, "base_link", "base_link", (0.002, 0.0, 0.0), (0, 0, 1),
                (1, 0, 0), (), "the empty `base` above the mount plate (approach = +x of the plate)",
                "Apache-2.0"),
    LibraryHand("barrett", "barrett", 3, "base_link", "base_link", (0.0, 0.0, 0.079), (0, 1, 0),
                (0, 0, 1), (), "nothing (x points toward fingers 1 and 2, z is the approach)",
                "BSD-2-Clause"),
    LibraryHand("schunk_svh", "schunk_svh", 5, "right_hand_e1", "right_hand_e1", (0.0, 0.0225, 0.055),
                (0, 0, 1), (0, 1, 0), (), "the empty `base_link` and the mount cylinder `right_hand_base_link`",
                "GPL-3.0 (fetched at use, never redistributed)"),
    LibraryHand("shadow", "shadow", 5, "palm", "palm", (0.0, -0.011, 0.050), (0, 0, 1), (0, -1, 0), (),
                "the forearm and wrist links with the two wrist joints", "Apache-2.0"),
    LibraryHand("shadow_mjcf", "shadow_mjcf", 5, "rh_palm", "rh_palm", (0.0, -0.012, 0.050), (0, 0, 1),
                (0, -1, 0), (), "forearm, wrist, WRJ1-2 and the free joint; J1/J2 tendon couplings "
                "are not read (they are tendons, not joint equalities)", "Apache-2.0"),
    LibraryHand("leap", "leap", 4, "palm", "palm", (-0.05, -0.02, -0.035), (1, 0, 0), (0, 0, -1), (),
                "the root's free joint", "MIT"),
)
