"""Derived hands: an existing hand with perturbed link lengths and joint ranges.

Implements the cross-embodiment zero-shot protocol of the supplementary material, section D.1:
new embodiments are derived from a training hand by modifying link lengths and joint limits,
and their similarity to the original is measured by eq. (6):

  S_link  = 1 - (1/L) sum_i |l'_i - l_i| / l_i
  S_joint = (1/J) sum_i |j'_i  cap  j_i| / |j'_i  cup  j_i|

`derive_hand` hits requested values of both exactly: every link length is scaled by
1 +- (1 - S_link), and every joint range is shrunk or shifted to IoU S_joint with the original.

Definitions used here (the paper gives none beyond eq. 6):
  * A link length is measured at every non-fixed joint whose origin translation is nonzero:
    l = ||origin translation||, the distance from the parent link's frame (its own joint) to this
    joint, i.e. the length of the parent link's segment. It is keyed by the joint's name.
  * A joint range is (lower, upper) of an actuated (non-fixed, non-mimic) revolute or prismatic
    joint; continuous joints have none and are left out. Eq. 6 writes L for both counts; here
    S_joint averages over the ranges (J of them), S_link over the measured lengths (L).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from trojax.errors import TrojaxError
from trojax.hand.description import Geometry, HandDescription, JointDesc

_MIN_LENGTH = 1e-9  # m; shorter origin translations are coincident frames, not segments
_MIN_S_LINK = 0.3  # keeps every scale factor 1 +- (1 - s) at or above 0.3
_RANGE_MODES = ("mixed", "shrink", "shift")


def _check_desc(desc, name: str = "desc") -> HandDescription:
  if not isinstance(desc, HandDescription):
    raise TrojaxError(f"{name}: must be a HandDescription, got {type(desc).__name__}")
  return desc


def link_lengths(desc: HandDescription) -> dict[str, float]:
  """Joint name -> length of the segment ending at it (see the module docstring)."""
  _check_desc(desc)
  out = {}
  for j in desc.joints:
    if j.type == "fixed":
      continue
    length = _length(j)
    if length > _MIN_LENGTH:
      out[j.name] = length
  return out


def joint_ranges(desc: HandDescription) -> dict[str, tuple[float, float]]:
  """Joint name -> (lower, upper) for the actuated revolute and prismatic joints."""
  _check_desc(desc)
  return {j.name: (float(j.lower), float(j.upper)) for j in desc.joints
          if j.type in ("revolute", "prismatic") and j.mimic is None}


def s_link(orig: HandDescription, derived: HandDescription) -> float:
  """Link alignment S_link of eq. (6), over the links measured on `orig` (1.0 if it has none)."""
  return _link_alignment(orig, derived)


def s_joint(orig: HandDescription, derived: HandDescription) -> float:
  """Joint overlap S_joint of eq. (6): mean IoU over the ranges of `orig` (1.0 if it has none)."""
  return _joint_overlap(orig, derived)


# derive_hand's keyword arguments shadow s_link and s_joint; it calls these.
def _link_alignment(orig: HandDescription, derived: HandDescription) -> float:
  lengths = link_lengths(orig)
  _check_desc(derived, "derived")
  if not lengths:
    return 1.0  # nothing to misalign
  errs = [abs(_length(derived.joint(name)) - l) / l for name, l in lengths.items()]
  return 1.0 - float(np.mean(errs))


def _length(j: JointDesc) -> float:
  return float(np.linalg.norm(np.asarray(j.origin, dtype=float)[:3, 3]))


def _joint_overlap(orig: HandDescription, derived: HandDescription) -> float:
  ranges = joint_ranges(orig)
  _check_desc(derived, "derived")
  if not ranges:
    return 1.0
  ious = []
  for name, (lo, hi) in ranges.items():
    j = derived.joint(name)
    ious.append(_iou(name, (lo, hi), (float(j.lower), float(j.upper))))
  return float(np.mean(ious))


def _iou(name: str, a: tuple[float, float], b: tuple[float, float]) -> float:
  wa, wb = a[1] - a[0], b[1] - b[0]
  if not (wa > 0 and wb > 0 and math.isfinite(wa) and math.isfinite(wb)):
    raise TrojaxError(f"joint {name!r}: ranges {a} and {b} must both have finite positive width")
  inter = max(0.0, min(a[1], b[1]) - max(a[0], b[0]))
  return inter / (wa + wb - inter)  # |A cup B| = |A| + |B| - |A cap B|, also when disjoint


def _check_s(name: str, value, floor: float | None = None) -> float:
  if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
    raise TrojaxError(f"{name}: must be a number in (0, 1], got {value!r}")
  if not 0.0 < value <= 1.0:  # also rejects NaN
    raise TrojaxError(f"{name}: must be in (0, 1], got {value!r}")
  if floor is not None and value < floor:
    raise TrojaxError(f"{name}: must be >= {floor} so every length factor 1 - (1 - {name}) "
                      f"stays >= {floor}, got {value!r}")
  return float(value)


def _link_scales(desc: HandDescription, s: float, rng: np.random.Generator) -> dict[str, float]:
  """Parent link -> factor 1 +- (1 - s), one random sign per link that has a measured segment.

  The factor belongs to the parent link, not the joint, so a link with several measured children
  (a palm) is scaled as one rigid body and its finger mounts stay on its edges.
  """
  measured = set(link_lengths(desc))
  parents = {j.parent for j in desc.joints if j.name in measured}
  scales = {}
  for link in desc.links:  # topological order: the draws do not depend on set ordering
    if link in parents:
      sign = 1.0 if rng.random() < 0.5 else -1.0
      scales[link] = 1.0 + sign * (1.0 - s)
  return scales


def _new_range(lo: float, hi: float, s: float, mode: str, rng: np.random.Generator):
  """A range with IoU exactly `s` against [lo, hi], keeping the rest value inside if it can.

  shrink: width s*w placed inside [lo, hi]; IoU = s*w / w.
  shift: same width moved by d = w(1-s)/(1+s); IoU = (w-d) / (w+d) = s.
  The rest value (0 clipped into [lo, hi], the open pose) stays reachable: always possible for a
  shrink, and for a shift unless s < 1/3 (then the direction is random).
  """
  w, rest = hi - lo, min(max(0.0, lo), hi)
  if mode == "shrink":
    nw = s * w
    a, b = max(lo, rest - nw), min(hi - nw, rest)  # lower bounds keeping rest inside; a <= b
    new_lo = a + rng.random() * (b - a)
    return new_lo, new_lo + nw
  d = w * (1.0 - s) / (1.0 + s)
  dirs = [sign for sign, ok in ((1.0, rest >= lo + d), (-1.0, rest <= hi - d)) if ok]
  sign = dirs[int(rng.integers(len(dirs)))] if dirs else (1.0 if rng.random() < 0.5 else -1.0)
  return lo + sign * d, hi + sign * d


def _derived_ranges(desc: HandDescription, s: float, mode: str,
                    rng: np.random.Generator) -> dict[str, tuple[float, float]]:
  out = {}
  for name, (lo, hi) in joint_ranges(desc).items():
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
      raise TrojaxError(f"hand {desc.name!r}: joint {name!r} range ({lo}, {hi}) must be finite "
                        "with lower < upper to be derived")
    m = mode if mode != "mixed" else ("shrink" if rng.random() < 0.5 else "shift")
    out[name] = (lo, hi) if s == 1.0 else _new_range(lo, hi, s, m, rng)
  return out


def _scale_geometry(g: Geometry, f: float) -> Geometry:
  """`g` scaled uniformly by `f` about its link's frame origin."""
  T = np.array(g.T_link_geom, dtype=float)
  T[:3, 3] *= f
  verts = None if g.vertices is None else np.asarray(g.vertices, dtype=float) * f
  # Both the file scale and loaded vertices scale, so either way of reading the mesh agrees.
  return dataclasses.replace(g, T_link_geom=T, size=np.asarray(g.size, dtype=float) * f,
                             scale=np.asarray(g.scale, dtype=float) * f, vertices=verts)


def _derive_joint(j: JointDesc, scales: dict[str, float],
                  ranges: dict[str, tuple[float, float]]) -> JointDesc:
  """`j` with its parent's scale applied to its origin translation and its range replaced.

  Every child joint of a scaled link moves with it (fixed ones too: the link is scaled as a
  whole). `post` belongs to the child and is kept; mimic joints keep source and coefficients.
  """
  origin = np.array(j.origin, dtype=float)
  origin[:3, 3] *= scales.get(j.parent, 1.0)
  lo, hi = ranges.get(j.name, (j.lower, j.upper))
  return dataclasses.replace(j, origin=origin, lower=float(lo), upper=float(hi))


def derive_hand(desc: HandDescription, *, s_link: float = 1.0, s_joint: float = 1.0,
                seed: int = 0, range_mode: str = "mixed") -> tuple[HandDescription, dict]:
  """A hand derived from `desc` whose eq. (6) similarities are `s_link` and `s_joint`.

  Link lengths: each link with a measured segment is scaled uniformly (its child joints'
  origin translations and its geometry) by 1 +- (1 - s_link), sign drawn per link; s_link must be
  in [0.3, 1]. Joint ranges: each is shrunk or shifted (`range_mode` 'shrink', 'shift' or
  'mixed': drawn per joint) to IoU s_joint with the original; s_joint in (0, 1]. Links without a
  measured segment (distal phalanges) keep their geometry. Returns the hand and a report with
  the achieved 's_link' and 's_joint' (recomputed by s_link()/s_joint()), 'link_scale'
  (link -> factor) and 'ranges' (joint -> new (lower, upper)).
  """
  _check_desc(desc)
  sl, sj = _check_s("s_link", s_link, _MIN_S_LINK), _check_s("s_joint", s_joint)
  if range_mode not in _RANGE_MODES:
    raise TrojaxError(f"range_mode: must be one of {_RANGE_MODES}, got {range_mode!r}")
  if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
    raise TrojaxError(f"seed: must be a non-negative int, got {seed!r}")
  # Independent streams: the link signs for a seed do not change with s_joint, and vice versa.
  link_rng, range_rng = np.random.default_rng(int(seed)).spawn(2)
  scales = _link_scales(desc, sl, link_rng)
  ranges = _derived_ranges(desc, sj, range_mode, range_rng)
  geometry = {link: tuple(_scale_geometry(g, scales[link]) for g in shapes) if link in scales
              else shapes for link, shapes in desc.geometry.items()}
  derived = dataclasses.replace(
      desc, name=f"{desc.name}_derived_l{sl:.2f}_j{sj:.2f}",
      joints=tuple(_derive_joint(j, scales, ranges) for j in desc.joints), geometry=geometry)
  report = {"s_link": _link_alignment(desc, derived), "s_joint": _joint_overlap(desc, derived),
            "link_scale": scales, "ranges": ranges}
  return derived, report
