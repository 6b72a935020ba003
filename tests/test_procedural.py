"""Procedural hands: valid URDF for yourdfpy, MuJoCo and trojax, and the layout contract."""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np
import pytest
import yourdfpy

from trojax.errors import TrojaxError
from trojax.hand.description import read_urdf, urdf_for_yourdfpy
from trojax.hand.procedural import (ProceduralRanges, procedural_rest, procedural_urdf,
                                    write_procedural_hand)

SEEDS = range(30)


def _load(text: str, tmp_path: Path, name: str = "hand.urdf") -> yourdfpy.URDF:
  path = tmp_path / name
  path.write_text(urdf_for_yourdfpy(text))
  return yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)


def _fingers(urdf: yourdfpy.URDF) -> dict[str, list[str]]:
  """Finger prefix -> its flexion joints, in order, from the joint names of the contract."""
  out: dict[str, list[str]] = {}
  for name in urdf.joint_map:
    m = re.fullmatch(r"(f\d+)_j(\d+)", name)
    if m:
      out.setdefault(m.group(1), []).append(name)
  return {f: sorted(js, key=lambda n: int(n.split("_j")[1])) for f, js in out.items()}


def _palm_size(urdf: yourdfpy.URDF) -> np.ndarray:
  (col,) = urdf.link_map["palm"].collisions
  assert col.geometry.box is not None
  # The box fills z in [-t, 0]: its top face is the grasping face, the frame's xy plane.
  np.testing.assert_allclose(col.origin[:3, 3], [0, 0, -col.geometry.box.size[2] / 2], atol=1e-12)
  return np.asarray(col.geometry.box.size)


def _tip(urdf: yourdfpy.URDF, finger: str, cfg: dict[str, float]) -> np.ndarray:
  """Fingertip in the palm frame with `cfg` and every other actuated joint at 0."""
  unknown = set(cfg) - set(urdf.actuated_joint_names)
  assert not unknown, unknown
  # A full vector: given a dict, yourdfpy only moves the joints named and keeps the rest.
  urdf.update_cfg(np.array([cfg.get(n, 0.0) for n in urdf.actuated_joint_names]))
  return urdf.get_transform(f"{finger}_tip", "palm")[:3, 3].copy()


@pytest.mark.parametrize("seed", SEEDS)
def test_structure_and_limits(seed, tmp_path):
  urdf = _load(procedural_urdf(seed), tmp_path)
  r = ProceduralRanges()
  assert urdf.robot.name == f"procedural_{seed}"
  assert urdf.base_link == "palm"
  fingers = _fingers(urdf)
  assert r.fingers[0] <= len(fingers) <= r.fingers[1]
  # Fingers are f1..fk, and f0 (the thumb) exists exactly when the opposition joint does.
  front = sorted(int(f[1:]) for f in fingers if f != "f0")
  assert front == list(range(1, len(front) + 1))
  assert ("f0" in fingers) == ("f0_opp" in urdf.joint_map)
  size = _palm_size(urdf)
  if "f0" in fingers:  # the thumb sits on a side edge, in the wrist half of the palm
    mount = urdf.joint_map["f0_opp"].origin[:3, 3]
    assert -size[0] / 2 < mount[0] < 0 and abs(mount[1]) == pytest.approx(size[1] / 2)
  for f in fingers.keys() - {"f0"}:  # the others on the front edge
    mount = urdf.joint_map[f"{f}_abd"].origin[:3, 3]
    assert mount[0] == pytest.approx(size[0] / 2) and abs(mount[1]) < size[1] / 2
  for f, flex in fingers.items():
    assert r.phalanges[0] <= len(flex) <= r.phalanges[1]
    assert f"{f}_abd" in urdf.joint_map and f"{f}_tip_joint" in urdf.joint_map
    assert urdf.joint_map[f"{f}_tip_joint"].type == "fixed"
    assert not urdf.link_map[f"{f}_tip"].collisions
  for j in urdf.robot.joints:
    if j.type != "fixed":
      assert j.limit.lower < j.limit.upper, j.name
      assert j.limit.lower <= 0.0 <= j.limit.upper, j.name  # the open pose is 0
      assert j.limit.effort > 0 and j.limit.velocity > 0, j.name
  for link in urdf.robot.links:
    assert link.inertial is not None and link.inertial.mass > 0, link.name
  assert r.palm_length[0] <= size[0] <= r.palm_length[1]
  assert r.palm_width[0] <= size[1]  # may be widened to fit the fingers, never narrowed
  assert r.palm_thickness[0] <= size[2] <= r.palm_thickness[1]


@pytest.mark.parametrize("seed", SEEDS)
def test_phalanx_geometry_spans_the_segment(seed, tmp_path):
  urdf = _load(procedural_urdf(seed), tmp_path)
  r = ProceduralRanges()
  for f, flex in _fingers(urdf).items():
    n = len(flex)
    for k in range(1, n + 1):
      nxt = f"{f}_j{k + 1}" if k < n else f"{f}_tip_joint"
      seg = urdf.joint_map[nxt].origin[:3, 3]
      assert seg[1] == seg[2] == 0 and seg[0] > 0  # the next joint lies on the phalanx's +x
      (col,) = urdf.link_map[f"{f}_p{k}"].collisions
      g, c = col.geometry, col.origin[0, 3]
      if g.cylinder is not None:
        # The shape's axis (its local z) must lie along the phalanx (+x of the link).
        np.testing.assert_allclose(col.origin[:3, 2], [1, 0, 0], atol=1e-8)
        assert r.phalanx_radius[0] <= g.cylinder.radius <= r.phalanx_radius[1]
        # Inner capsules run joint to joint; the distal one's cap ends at the tip frame.
        end = c + g.cylinder.length / 2 + (g.cylinder.radius if k == n else 0.0)
        assert end == pytest.approx(seg[0], abs=1e-8)
        assert c - g.cylinder.length / 2 == pytest.approx(0.0, abs=1e-8)
      else:
        assert g.box is not None
        assert c == pytest.approx(seg[0] / 2, abs=1e-8)
        assert g.box.size[0] == pytest.approx(seg[0], abs=1e-8)
      assert r.phalanx_length[0] - 1e-8 <= seg[0] <= r.phalanx_length[1] + 1e-8


def test_trojax_reads_capsules(tmp_path):
  path = write_procedural_hand(0, tmp_path / "p0.urdf")
  desc = read_urdf(path)
  kinds = [g.kind for link in desc.links if re.fullmatch(r"f\d+_p\d+", link)
           for g in desc.geometry[link]]
  assert "capsule" in kinds and "cylinder" not in kinds
  assert desc.root == "palm" and desc.name == "procedural_0"


def test_counts_vary_across_seeds(tmp_path):
  texts = [procedural_urdf(s) for s in range(60)]
  finger_counts, phalanx_counts = set(), set()
  for t in texts:
    flex = re.findall(r'<joint name="(f\d+)_j\d+"', t)
    finger_counts.add(len(set(flex)))
    phalanx_counts.update(flex.count(f) for f in set(flex))
  assert finger_counts == {2, 3, 4, 5}
  assert phalanx_counts == {2, 3, 4}
  assert sum("f0_opp" in t for t in texts) not in (0, 60)  # thumbs, and hands without
  assert sum("<mimic" in t for t in texts) not in (0, 60)
  assert sum(t.count("<box") for t in texts) > 60  # some phalanges are boxes, not only palms


def test_deterministic():
  assert procedural_urdf(7) == procedural_urdf(7)
  assert procedural_urdf(7) != procedural_urdf(8)
  assert procedural_rest(7) == procedural_rest(7)


@pytest.mark.parametrize("seed", SEEDS)
def test_mujoco_loads(seed, tmp_path):
  text = urdf_for_yourdfpy(procedural_urdf(seed))
  model = mujoco.MjModel.from_xml_string(text)
  moving = re.findall(r'type="(revolute)"', text)
  assert model.njnt == len(moving)
  assert model.neq == text.count("<mimic")  # MuJoCo turns each mimic into a joint equality


@pytest.mark.parametrize("seed", SEEDS)
def test_rest_pose(seed, tmp_path):
  urdf = _load(procedural_urdf(seed), tmp_path)
  rest = procedural_rest(seed)
  assert set(rest) == set(urdf.actuated_joint_names)
  assert all(v == 0.0 for v in rest.values())


@pytest.mark.parametrize("seed", SEEDS)
def test_fingertips_at_zero_pose(seed, tmp_path):
  urdf = _load(procedural_urdf(seed), tmp_path)
  length, width, thickness = _palm_size(urdf)
  for f in _fingers(urdf):
    tip = _tip(urdf, f, {})
    if f == "f0":
      assert abs(tip[1]) > width / 2  # the thumb sticks out beside the palm
    else:
      assert tip[0] > length / 2  # beyond the palm's front edge
    # Open fingers lie flat, at the palm's mid-thickness, below the grasping face.
    assert tip[2] == pytest.approx(-thickness / 2, abs=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_positive_flexion_closes(seed, tmp_path):
  urdf = _load(procedural_urdf(seed), tmp_path)
  actuated = set(urdf.actuated_joint_names)
  for f, flex in _fingers(urdf).items():
    z0 = _tip(urdf, f, {})[2]
    for j in flex:
      if j in actuated:  # a mimic joint moves with its source
        assert _tip(urdf, f, {j: 0.3})[2] > z0 + 1e-3, j
    # Curling the whole finger brings its tip above the grasping face, toward an object.
    assert _tip(urdf, f, {j: 1.0 for j in flex if j in actuated})[2] > 0.0, f


@pytest.mark.parametrize("seed", [s for s in range(60) if "f0_opp" in procedural_urdf(s)][:10])
def test_opposition_turns_thumb_toward_fingers(seed, tmp_path):
  urdf = _load(procedural_urdf(seed), tmp_path)
  lim = urdf.joint_map["f0_opp"].limit
  side = np.sign(urdf.joint_map["f0_opp"].origin[1, 3])  # which side edge the thumb is on
  for opp, inward in ((0.0, False), (lim.upper, True)):
    start = _tip(urdf, "f0", {"f0_opp": opp})
    moved = _tip(urdf, "f0", {"f0_opp": opp, "f0_j1": 0.3}) - start
    assert moved[2] > 1e-3  # closing curls up, out of the grasping face, either way
    if inward:  # opposed, closing also comes across toward the fingers' side (y -> 0)
      assert side * moved[1] < -1e-3
    else:  # unopposed, the curl stays in the thumb's vertical plane
      heading = urdf.joint_map["f0_opp"].origin[:3, 0]
      assert abs(np.cross(heading, moved)[2]) < 1e-9


def test_write_is_atomic_and_matches(tmp_path):
  out = write_procedural_hand(3, tmp_path / "sub" / "hand.urdf")
  assert out.read_text() == procedural_urdf(3)
  assert [p.name for p in out.parent.iterdir()] == ["hand.urdf"]  # no temp file left


@pytest.mark.parametrize("field, value", [
    ("fingers", (1, 3)),
    ("fingers", (4, 3)),
    ("fingers", (2, 6)),
    ("phalanges", (1, 3)),
    ("phalanges", (2, 5)),
    ("phalanges", (2.0, 3)),
    ("palm_length", (0.1, 0.05)),
    ("palm_width", (-0.01, 0.05)),
    ("palm_thickness", (0.02, float("nan"))),
    ("phalanx_radius", (0.012, 0.007)),
    ("phalanx_length", (0.01, 0.05)),  # shorter than a phalanx radius
    ("p_thumb", 1.5),
    ("p_box", -0.1),
])
def test_bad_ranges(field, value):
  with pytest.raises(TrojaxError, match=field):
    ProceduralRanges(**{field: value})


@pytest.mark.parametrize("seed", [-1, 1.5, "3", True])
def test_bad_seed(seed):
  with pytest.raises(TrojaxError, match="seed"):
    procedural_urdf(seed)


def test_custom_ranges_respected(tmp_path):
  r = ProceduralRanges(fingers=(3, 3), phalanges=(4, 4), p_thumb=0.0, p_box=1.0, p_mimic=0.0)
  for seed in range(5):
    fingers = _fingers(_load(procedural_urdf(seed, r), tmp_path))
    assert sorted(fingers) == ["f1", "f2", "f3"]
    assert all(len(js) == 4 for js in fingers.values())
    text = procedural_urdf(seed, r)
    assert "<capsule" not in text and "<mimic" not in text


def test_distinct_hands_cover_every_structure_of_the_procedural_test_hands():
  """tests/hands.py's PROCEDURAL_DISTINCT, which the compile-bound tests run on instead of all of
  PROCEDURAL, has each (finger count, thumb, mimic joint) combination that PROCEDURAL has."""
  from hands import PROCEDURAL, PROCEDURAL_DISTINCT
  from trojax.hand.library import load_description

  def structure(name):
    desc, _, _ = load_description(name)
    fingers = {j.name.split("_")[0] for j in desc.joints if "_" in j.name}
    return len(fingers), "f0" in fingers, any(j.mimic for j in desc.joints)

  every = {structure(n) for n in PROCEDURAL}
  assert {structure(n) for n in PROCEDURAL_DISTINCT} == every and len(every) == len(PROCEDURAL_DISTINCT)
