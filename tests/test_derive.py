"""Derived hands (supplementary D.1, eq. 6): requested similarities are hit exactly.

The similarities are recomputed here from the two descriptions' joint origins and limits with a
few lines of numpy, not with trojax.hand.derive's own measures.
"""

from __future__ import annotations

import numpy as np
import pytest

from trojax.errors import TrojaxError
from trojax.hand import derive
from trojax.hand.derive import derive_hand
from trojax.hand.description import read_urdf
from trojax.hand.procedural import procedural_rest, write_procedural_hand

# 0: thumb; 1, 12: mimic; 4: neither; 35: thumb and mimic.
SEEDS = (0, 1, 4, 12, 35)
LEVELS = (1.0, 0.9, 0.8, 0.7)


@pytest.fixture(scope="module")
def hands(tmp_path_factory):
  d = tmp_path_factory.mktemp("hands")
  return {s: read_urdf(write_procedural_hand(s, d / f"p{s}.urdf")) for s in SEEDS}


def _measured(desc):
  """(joint names, lengths) of non-fixed joints with a nonzero origin translation."""
  names = [j.name for j in desc.joints
           if j.type != "fixed" and np.linalg.norm(j.origin[:3, 3]) > 1e-9]
  return names, np.array([np.linalg.norm(desc.joint(n).origin[:3, 3]) for n in names])


def _independent_s_link(orig, new) -> float:
  names, l = _measured(orig)
  l2 = np.array([np.linalg.norm(new.joint(n).origin[:3, 3]) for n in names])
  return 1.0 - float(np.mean(np.abs(l2 - l) / l))


def _independent_s_joint(orig, new) -> float:
  ious = []
  for j in orig.joints:
    if j.type in ("revolute", "prismatic") and j.mimic is None:
      k = new.joint(j.name)
      inter = max(0.0, min(j.upper, k.upper) - max(j.lower, k.lower))
      union = (j.upper - j.lower) + (k.upper - k.lower) - inter
      ious.append(inter / union)
  return float(np.mean(ious))


def test_fixture_covers_thumb_and_mimic(hands):
  joints = [j for d in hands.values() for j in d.joints]
  assert any(j.name == "f0_opp" for j in joints)
  assert any(j.mimic is not None for j in joints)


@pytest.mark.parametrize("mode", ["mixed", "shrink", "shift"])
@pytest.mark.parametrize("s", LEVELS)
@pytest.mark.parametrize("seed", SEEDS)
def test_requested_similarity_is_achieved(hands, seed, s, mode):
  orig = hands[seed]
  for sl, sj in ((s, 1.0), (1.0, s), (s, s)):
    new, report = derive_hand(orig, s_link=sl, s_joint=sj, seed=seed, range_mode=mode)
    assert _independent_s_link(orig, new) == pytest.approx(sl, abs=1e-9)
    assert _independent_s_joint(orig, new) == pytest.approx(sj, abs=1e-9)
    assert report["s_link"] == pytest.approx(sl, abs=1e-9)
    assert report["s_joint"] == pytest.approx(sj, abs=1e-9)
    assert new.name == f"{orig.name}_derived_l{sl:.2f}_j{sj:.2f}"


@pytest.mark.parametrize("s", LEVELS[1:])
@pytest.mark.parametrize("seed", SEEDS)
def test_every_link_and_range_changes_by_the_same_amount(hands, seed, s):
  orig = hands[seed]
  new, report = derive_hand(orig, s_link=s, s_joint=s, seed=seed)
  names, l = _measured(orig)
  l2 = np.array([np.linalg.norm(new.joint(n).origin[:3, 3]) for n in names])
  # Not an average hiding large and small errors: every segment is off by exactly 1 - s.
  np.testing.assert_allclose(np.abs(l2 / l - 1.0), 1.0 - s, atol=1e-12)
  assert set(report["link_scale"].values()) <= {1.0 - (1.0 - s), 1.0 + (1.0 - s)}
  rest = procedural_rest(seed)
  for j, k in zip(orig.joints, new.joints):
    if j.type != "fixed":
      assert k.lower < k.upper, k.name
    if j.type == "revolute" and j.mimic is None:
      w, w2 = j.upper - j.lower, k.upper - k.lower
      assert w2 == pytest.approx(w, abs=1e-12) or w2 == pytest.approx(s * w, abs=1e-12), k.name
      assert report["ranges"][k.name] == (k.lower, k.upper)
      # The open rest pose stays reachable (always possible for s >= 1/3).
      assert k.lower <= rest[k.name] <= k.upper, k.name


@pytest.mark.parametrize("seed", SEEDS)
def test_s_one_is_identical(hands, seed):
  orig = hands[seed]
  new, report = derive_hand(orig, s_link=1.0, s_joint=1.0, seed=seed)
  assert new.links == orig.links and new.root == orig.root
  for j, k in zip(orig.joints, new.joints, strict=True):
    assert (j.name, j.type, j.parent, j.child, j.mimic) == (k.name, k.type, k.parent, k.child,
                                                            k.mimic)
    np.testing.assert_array_equal(j.origin, k.origin)
    np.testing.assert_array_equal(j.axis, k.axis)
    assert (j.lower, j.upper) == (k.lower, k.upper)
  for link, shapes in orig.geometry.items():
    for g, h in zip(shapes, new.geometry[link], strict=True):
      np.testing.assert_array_equal(g.T_link_geom, h.T_link_geom)
      np.testing.assert_array_equal(g.size, h.size)
  assert report["s_link"] == 1.0 and report["s_joint"] == 1.0


@pytest.mark.parametrize("seed", SEEDS)
def test_links_scale_as_rigid_bodies(hands, seed):
  orig = hands[seed]
  new, report = derive_hand(orig, s_link=0.7, s_joint=1.0, seed=seed)
  scale = report["link_scale"]
  assert "palm" in scale
  for link, shapes in orig.geometry.items():
    f = scale.get(link, 1.0)  # links without a measured segment (distal phalanges) stay
    for g, h in zip(shapes, new.geometry[link], strict=True):
      np.testing.assert_allclose(h.size, f * g.size, rtol=1e-12)
      np.testing.assert_allclose(h.T_link_geom[:3, 3], f * g.T_link_geom[:3, 3], rtol=1e-12)
      np.testing.assert_array_equal(h.T_link_geom[:3, :3], g.T_link_geom[:3, :3])
  # The palm and its finger mounts scale together: the fingers stay on the palm's front edge.
  (box,) = new.geometry["palm"]
  for j in new.joints:
    if j.parent == "palm" and j.name != "f0_opp":
      assert j.origin[0, 3] == pytest.approx(box.size[0] / 2, abs=1e-9)  # URDF text: 9 digits
  # Only translations change; the joint frames' orientations and axes do not.
  for j, k in zip(orig.joints, new.joints):
    np.testing.assert_array_equal(j.origin[:3, :3], k.origin[:3, :3])
    np.testing.assert_array_equal(j.axis, k.axis)


@pytest.mark.parametrize("seed", (1, 12, 35))
def test_mimic_joints_keep_following(hands, seed):
  orig = hands[seed]
  new, _ = derive_hand(orig, s_link=0.8, s_joint=0.8, seed=3)
  names = {j.name for j in new.joints}
  mimics = [(j, new.joint(j.name)) for j in orig.joints if j.mimic is not None]
  assert mimics
  for j, k in mimics:
    assert k.mimic == j.mimic and k.mimic.source in names
    assert new.joint(k.mimic.source).type != "fixed"
    assert (k.lower, k.upper) == (j.lower, j.upper)  # follows its source; not in S_joint


def test_deterministic_and_seeded(hands):
  orig = hands[0]
  a, ra = derive_hand(orig, s_link=0.8, s_joint=0.8, seed=5)
  b, rb = derive_hand(orig, s_link=0.8, s_joint=0.8, seed=5)
  c, rc = derive_hand(orig, s_link=0.8, s_joint=0.8, seed=6)
  assert ra == rb and ra != rc
  for j, k in zip(a.joints, b.joints):
    np.testing.assert_array_equal(j.origin, k.origin)
  # Link signs come from their own stream: changing s_joint leaves them alone.
  _, rd = derive_hand(orig, s_link=0.8, s_joint=0.5, seed=5)
  assert rd["link_scale"] == ra["link_scale"]


def test_measures_match_independent(hands):
  orig = hands[35]
  new, _ = derive_hand(orig, s_link=0.75, s_joint=0.6, seed=2)
  assert derive.s_link(orig, new) == pytest.approx(_independent_s_link(orig, new), abs=1e-12)
  assert derive.s_joint(orig, new) == pytest.approx(_independent_s_joint(orig, new), abs=1e-12)
  names, l = _measured(orig)
  assert derive.link_lengths(orig) == pytest.approx(dict(zip(names, l)))
  assert set(derive.joint_ranges(orig)) == {j.name for j in orig.joints
                                            if j.type == "revolute" and j.mimic is None}


def test_disjoint_ranges_iou_is_zero(hands):
  # The union of disjoint ranges is their total width, not the hull: IoU 0 either way, but a
  # shifted-by-more-than-width range must not count as overlapping.
  import dataclasses
  orig = hands[4]
  joints = tuple(dataclasses.replace(j, lower=j.lower + 10.0, upper=j.upper + 10.0)
                 if j.type == "revolute" and j.mimic is None else j for j in orig.joints)
  assert derive.s_joint(orig, dataclasses.replace(orig, joints=joints)) == 0.0


@pytest.mark.parametrize("kwargs, field", [
    ({"s_link": 0.0}, "s_link"),
    ({"s_link": -0.5}, "s_link"),
    ({"s_link": 1.1}, "s_link"),
    ({"s_link": 0.29}, "s_link"),
    ({"s_link": float("nan")}, "s_link"),
    ({"s_link": True}, "s_link"),
    ({"s_joint": 0.0}, "s_joint"),
    ({"s_joint": 1.5}, "s_joint"),
    ({"s_joint": "0.9"}, "s_joint"),
    ({"range_mode": "grow"}, "range_mode"),
    ({"seed": -1}, "seed"),
])
def test_bad_arguments(hands, kwargs, field):
  with pytest.raises(TrojaxError, match=field):
    derive_hand(hands[0], **kwargs)


def test_bad_description():
  with pytest.raises(TrojaxError, match="desc"):
    derive_hand("procedural:0", s_link=0.9)


def test_boundary_values_accepted(hands):
  _, r = derive_hand(hands[0], s_link=0.3, s_joint=0.05, seed=1)
  assert r["s_link"] == pytest.approx(0.3, abs=1e-9)
  assert r["s_joint"] == pytest.approx(0.05, abs=1e-9)
