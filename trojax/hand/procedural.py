"""Procedural dexterous hands, written as URDF text.

Random but realistic hands (2 to 5 fingers, 2 to 4 phalanges each, an optional opposable thumb)
for testing the cross-embodiment pipeline on embodiments no one hand-tuned. Each seed gives one
hand, always the same (numpy `default_rng(seed)`).

Layout contract (other code relies on it):
  * Root link `palm`, one box collision. The palm link frame is the canonical palm frame: origin at
    the palm centre on the inner (grasping) face, +x from the wrist toward the fingers, +z the palm
    normal out of the grasping face (toward an object), y = z x x. The box fills z in [-t, 0].
  * Non-thumb fingers are `f1` .. `fk`, mounted on the front edge (x = +length/2) and spread along
    y. The thumb, when present, is `f0`, mounted on a side edge near the wrist; so `f0_*` exists
    iff the hand has a thumb. The finger count (`ProceduralRanges.fingers`) includes the thumb.
  * Finger i: joint `f{i}_abd` (abduction, revolute about the mount's z, the palm normal) into the
    geometry-less link `f{i}_base`; flexion joints `f{i}_j{k}` (k = 1..n) into the phalanges
    `f{i}_p{k}`, each extending along its own +x, a `<capsule>` (trojax-only tag, see
    `urdf_for_yourdfpy`) or a box; then the fixed joint `f{i}_tip_joint` into the frame link
    `f{i}_tip` at the fingertip surface. The thumb has one more joint first: `f0_opp`
    (opposition, about the thumb's long axis) from the palm into link `f0_opp_link`, then
    `f0_abd` at the same point.
  * Positive flexion closes the finger: the flexion axis is -y of the phalanx frame, so the
    finger curls toward +z. Positive opposition turns the thumb's curl plane toward the palm
    centre line, so a closing thumb comes across to the fingers.
  * The open rest pose (`procedural_rest`) is all joints at 0 (every range contains 0).
  * With probability `p_mimic` one finger's last flexion joint mimics the one before it.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

from trojax.errors import TrojaxError
from trojax.files import atomic_write

# Bumped whenever a seed's hand changes, so caches of written hands can key on it.
GENERATOR_VERSION = 1
_DENSITY = 1000.0  # kg/m^3, water: about right for a plastic/aluminium hand
_FRAME_MASS = 1e-3  # kg, for geometry-less links (MuJoCo rejects massless moving bodies)
_FRAME_INERTIA = 1e-8  # kg m^2
_GAP = 1.1  # neighbouring fingers sit at least 1.1 diameters apart on the palm edge
_EFFORT = 2.0  # N m
_VELOCITY = 4.0  # rad/s


@dataclasses.dataclass(frozen=True)
class ProceduralRanges:
  """Sampling ranges (min, max), both inclusive; lengths in metres, angles in radians."""

  # Fingers per hand, thumb included; 2..5.
  fingers: tuple[int, int] = (2, 5)
  # Phalanges (flexion joints) per finger, drawn per finger; 2..4.
  phalanges: tuple[int, int] = (2, 4)
  # Palm length along x (wrist to finger edge).
  palm_length: tuple[float, float] = (0.06, 0.11)
  # Palm width along y; widened when the fingers would not fit side by side on it.
  palm_width: tuple[float, float] = (0.05, 0.10)
  # Palm thickness along z.
  palm_thickness: tuple[float, float] = (0.015, 0.03)
  # Length of one phalanx, joint to joint (the distal one: joint to tip surface).
  phalanx_length: tuple[float, float] = (0.02, 0.055)
  # Phalanx radius (boxes: half the side), one per hand.
  phalanx_radius: tuple[float, float] = (0.007, 0.012)
  # Probability that the hand has an opposable thumb (needs fingers >= 2).
  p_thumb: float = 0.5
  # Probability that a phalanx is a box instead of a capsule.
  p_box: float = 0.25
  # Probability that one finger's last flexion joint mimics the previous one.
  p_mimic: float = 0.2

  def __post_init__(self):
    _check_int_range("fingers", self.fingers, 2, 5)
    _check_int_range("phalanges", self.phalanges, 2, 4)
    for name in ("palm_length", "palm_width", "palm_thickness", "phalanx_length",
                 "phalanx_radius"):
      _check_float_range(name, getattr(self, name))
    for name in ("p_thumb", "p_box", "p_mimic"):
      p = getattr(self, name)
      if not isinstance(p, (int, float)) or not 0.0 <= p <= 1.0:
        raise TrojaxError(f"ProceduralRanges.{name}: must be a probability in [0, 1], got {p!r}")
    if self.phalanx_length[0] <= self.phalanx_radius[1]:
      # The distal capsule's straight part is length - radius; it must stay positive.
      raise TrojaxError("ProceduralRanges.phalanx_length: minimum must exceed the phalanx_radius "
                        f"maximum, got {self.phalanx_length} vs {self.phalanx_radius}")


def _check_int_range(name: str, value, lo: int, hi: int) -> None:
  ok = (isinstance(value, tuple) and len(value) == 2
        and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in value))
  if not ok:
    raise TrojaxError(f"ProceduralRanges.{name}: must be a (min, max) pair of ints, got {value!r}")
  if not lo <= value[0] <= value[1] <= hi:
    raise TrojaxError(f"ProceduralRanges.{name}: need {lo} <= min <= max <= {hi}, got {value}")


def _check_float_range(name: str, value) -> None:
  ok = (isinstance(value, tuple) and len(value) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value))
  if not ok:
    raise TrojaxError(f"ProceduralRanges.{name}: must be a (min, max) pair of numbers, "
                      f"got {value!r}")
  if not (math.isfinite(value[0]) and math.isfinite(value[1]) and 0.0 < value[0] <= value[1]):
    raise TrojaxError(f"ProceduralRanges.{name}: need 0 < min <= max (finite), got {value}")


# ---------------------------------------------------------------------------------------------
# The sampled hand, before it becomes text.


@dataclasses.dataclass(frozen=True)
class _Shape:
  kind: str  # 'box' (size: full sides) or 'capsule' (size: radius, straight length along z)
  size: tuple[float, ...]
  xyz: tuple[float, float, float]
  rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class _Joint:
  name: str
  type: str
  parent: str
  child: str
  xyz: tuple[float, float, float]
  rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
  axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
  lower: float = 0.0
  upper: float = 0.0
  mimic: tuple[str, float] | None = None  # (source joint, multiplier); offset is always 0


@dataclasses.dataclass
class _Hand:
  links: list[tuple[str, _Shape | None]] = dataclasses.field(default_factory=list)
  joints: list[_Joint] = dataclasses.field(default_factory=list)


def _check_seed(seed) -> int:
  if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
    raise TrojaxError(f"seed: must be a non-negative int, got {seed!r}")
  return int(seed)


def _check_ranges(ranges) -> ProceduralRanges:
  if not isinstance(ranges, ProceduralRanges):
    raise TrojaxError(f"ranges: must be a ProceduralRanges, got {type(ranges).__name__}")
  return ranges


def _uniform(rng: np.random.Generator, pair: tuple[float, float]) -> float:
  return float(rng.uniform(pair[0], pair[1]))


def _palm_and_radius(rng, ranges: ProceduralRanges,
                     k_front: int) -> tuple[float, float, float, float]:
  """Palm (length, width, thickness) and the hand's phalanx radius, fingers fitting the edge."""
  length, width = _uniform(rng, ranges.palm_length), _uniform(rng, ranges.palm_width)
  thickness = _uniform(rng, ranges.palm_thickness)
  # k fingers of radius r need width >= r * (2 + 2 * GAP * (k - 1)) for the given gap.
  per_r = 2.0 + 2.0 * _GAP * max(k_front - 1, 0)
  r_lo, r_hi = ranges.phalanx_radius
  r_fit = width / per_r
  if r_fit < r_lo:
    width = r_lo * per_r  # widen rather than leave the radius range
    r_fit = r_lo
  radius = float(rng.uniform(r_lo, min(r_hi, r_fit)))
  return length, width, thickness, radius


def _sample(seed: int, ranges: ProceduralRanges) -> _Hand:
  """The hand for `seed`: every random draw happens here, in a fixed order."""
  rng = np.random.default_rng(seed)
  n = int(rng.integers(ranges.fingers[0], ranges.fingers[1] + 1))
  thumb = bool(rng.random() < ranges.p_thumb)
  k_front = n - 1 if thumb else n
  length, width, thickness, radius = _palm_and_radius(rng, ranges, k_front)
  hand = _Hand()
  hand.links.append(("palm", _Shape("box", (length, width, thickness), (0.0, 0.0, -thickness / 2))))
  # Fingers centred at mid-thickness on the front edge, evenly spread, fanning out slightly.
  half = width / 2 - radius
  ys = np.linspace(-half, half, k_front) if k_front > 1 else np.zeros(1)
  splay = _uniform(rng, (0.0, 0.12))
  for i, y in enumerate(ys, start=1):
    yaw = splay * float(y) / (width / 2)
    _finger(rng, ranges, hand, f"f{i}", (length / 2, float(y), -thickness / 2), yaw, radius, None)
  if thumb:
    side = 1.0 if rng.random() < 0.5 else -1.0
    x = -length * _uniform(rng, (0.1, 0.4))
    yaw = side * _uniform(rng, (0.5, 1.0))  # points forward and outward
    _finger(rng, ranges, hand, "f0", (x, side * width / 2, -thickness / 2), yaw, radius, side)
  if rng.random() < ranges.p_mimic:
    _add_mimic(rng, hand)
  return hand


def _finger(rng, ranges: ProceduralRanges, hand: _Hand, name: str, mount, yaw: float,
            radius: float, thumb_side: float | None) -> None:
  """Append one finger's links and joints; `thumb_side` (+-1: which side of the palm) or None."""
  parent, origin = "palm", (mount, (0.0, 0.0, yaw))
  if thumb_side is not None:
    # Opposition: about the thumb's long axis; the sign turns the curl toward the palm centre.
    lo, hi = -_uniform(rng, (0.0, 0.1)), _uniform(rng, (0.9, 1.4))
    hand.links.append((f"{name}_opp_link", None))
    hand.joints.append(_Joint(f"{name}_opp", "revolute", "palm", f"{name}_opp_link", *origin,
                              axis=(thumb_side, 0.0, 0.0), lower=lo, upper=hi))
    parent, origin = f"{name}_opp_link", ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
  a = _uniform(rng, (0.2, 0.4))
  hand.links.append((f"{name}_base", None))
  hand.joints.append(_Joint(f"{name}_abd", "revolute", parent, f"{name}_base", *origin,
                            axis=(0.0, 0.0, 1.0), lower=-a, upper=a))
  count = int(rng.integers(ranges.phalanges[0], ranges.phalanges[1] + 1))
  # Proximal phalanges are the longest, as in human and most robot hands.
  lengths = sorted((_uniform(rng, ranges.phalanx_length) for _ in range(count)), reverse=True)
  prev, offset = f"{name}_base", 0.0
  for k, seg in enumerate(lengths, start=1):
    link = f"{name}_p{k}"
    box = bool(rng.random() < ranges.p_box)
    hand.links.append((link, _phalanx_shape(seg, radius, box, distal=k == count)))
    lo, hi = -_uniform(rng, (0.0, 0.15)), _uniform(rng, (1.2, 1.7))
    hand.joints.append(_Joint(f"{name}_j{k}", "revolute", prev, link, (offset, 0.0, 0.0),
                              axis=(0.0, -1.0, 0.0), lower=lo, upper=hi))
    prev, offset = link, seg
  hand.links.append((f"{name}_tip", None))
  hand.joints.append(_Joint(f"{name}_tip_joint", "fixed", prev, f"{name}_tip", (offset, 0.0, 0.0)))


def _phalanx_shape(seg: float, radius: float, box: bool, distal: bool) -> _Shape:
  """Phalanx from its joint (x = 0) to the next joint (x = seg), or to the tip surface if distal."""
  if box:
    return _Shape("box", (seg, 2 * radius, 2 * radius), (seg / 2, 0.0, 0.0))
  # A capsule's axis is its local z: pitch it by pi/2 onto the phalanx's x. Inner capsules run
  # joint to joint (their caps overlap the neighbours); the distal one ends at the tip surface.
  straight = seg - radius if distal else seg
  return _Shape("capsule", (radius, straight), (straight / 2, 0.0, 0.0), (0.0, math.pi / 2, 0.0))


def _add_mimic(rng, hand: _Hand) -> None:
  """Make one finger's last flexion joint follow the previous flexion joint."""
  fingers = sorted({j.name.split("_")[0] for j in hand.joints})
  finger = fingers[int(rng.integers(len(fingers)))]
  flex = [i for i, j in enumerate(hand.joints) if j.name.startswith(f"{finger}_j")]
  src, dst = hand.joints[flex[-2]], hand.joints[flex[-1]]
  mult = _uniform(rng, (0.6, 1.0))
  hand.joints[flex[-1]] = dataclasses.replace(dst, mimic=(src.name, mult))


# ---------------------------------------------------------------------------------------------
# Text.


def _f(*values: float) -> str:
  return " ".join(f"{v:.9g}" for v in values)


def _inertial(shape: _Shape | None) -> str:
  """Solid-body inertial at the shape centre, density 1000 kg/m^3 (capsules as cylinders)."""
  if shape is None:
    m, diag, xyz, rpy = _FRAME_MASS, (_FRAME_INERTIA,) * 3, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
  elif shape.kind == "box":
    a, b, c = shape.size
    m = _DENSITY * a * b * c
    diag = (m * (b * b + c * c) / 12, m * (a * a + c * c) / 12, m * (a * a + b * b) / 12)
    xyz, rpy = shape.xyz, shape.rpy
  else:
    r, straight = shape.size
    m = _DENSITY * (math.pi * r * r * straight + 4.0 / 3.0 * math.pi * r ** 3)
    h = straight + 2 * r
    side = m * (3 * r * r + h * h) / 12
    diag, xyz, rpy = (side, side, m * r * r / 2), shape.xyz, shape.rpy
  return (f'    <inertial>\n      <origin xyz="{_f(*xyz)}" rpy="{_f(*rpy)}"/>\n'
          f'      <mass value="{_f(m)}"/>\n'
          f'      <inertia ixx="{_f(diag[0])}" ixy="0" ixz="0" iyy="{_f(diag[1])}" iyz="0" '
          f'izz="{_f(diag[2])}"/>\n    </inertial>\n')


def _link_xml(name: str, shape: _Shape | None) -> str:
  body = _inertial(shape)
  if shape is not None:
    if shape.kind == "box":
      geom = f'<box size="{_f(*shape.size)}"/>'
    else:
      geom = f'<capsule radius="{_f(shape.size[0])}" length="{_f(shape.size[1])}"/>'
    body += (f'    <collision>\n      <origin xyz="{_f(*shape.xyz)}" rpy="{_f(*shape.rpy)}"/>\n'
             f'      <geometry>{geom}</geometry>\n    </collision>\n')
  return f'  <link name="{name}">\n{body}  </link>\n'


def _joint_xml(j: _Joint) -> str:
  s = (f'  <joint name="{j.name}" type="{j.type}">\n    <parent link="{j.parent}"/>\n'
       f'    <child link="{j.child}"/>\n    <origin xyz="{_f(*j.xyz)}" rpy="{_f(*j.rpy)}"/>\n')
  if j.type != "fixed":
    s += (f'    <axis xyz="{_f(*j.axis)}"/>\n    <limit lower="{_f(j.lower)}" '
          f'upper="{_f(j.upper)}" effort="{_f(_EFFORT)}" velocity="{_f(_VELOCITY)}"/>\n')
  if j.mimic is not None:
    s += f'    <mimic joint="{j.mimic[0]}" multiplier="{_f(j.mimic[1])}" offset="0"/>\n'
  return s + "  </joint>\n"


def procedural_urdf(seed: int, ranges: ProceduralRanges = ProceduralRanges()) -> str:
  """URDF text of the procedural hand `procedural_{seed}` (layout: see the module docstring)."""
  seed, ranges = _check_seed(seed), _check_ranges(ranges)
  hand = _sample(seed, ranges)
  parts = ['<?xml version="1.0"?>\n', f'<robot name="procedural_{seed}">\n']
  parts += [_link_xml(name, shape) for name, shape in hand.links]
  parts += [_joint_xml(j) for j in hand.joints]
  parts.append("</robot>\n")
  return "".join(parts)


def write_procedural_hand(seed: int, path: str | os.PathLike,
                          ranges: ProceduralRanges = ProceduralRanges()) -> Path:
  """Write `procedural_urdf(seed, ranges)` to `path` atomically (temp file, then os.replace)."""
  text = procedural_urdf(seed, ranges)
  return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def procedural_rest(seed: int, ranges: ProceduralRanges = ProceduralRanges()) -> dict[str, float]:
  """Open rest pose of the actuated (non-fixed, non-mimic) joints: 0, clipped into the limits."""
  seed, ranges = _check_seed(seed), _check_ranges(ranges)
  hand = _sample(seed, ranges)
  return {j.name: float(np.clip(0.0, j.lower, j.upper))
          for j in hand.joints if j.type != "fixed" and j.mimic is None}
