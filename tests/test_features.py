"""Graph-link features: BPS definition, padding, and the footprint telling same-shaped links apart."""

from __future__ import annotations

import numpy as np
import pytest

import trojax
from trojax.hand.features import NUM_BPS, bps_basis, bps_feature


def test_bps_basis_is_fixed_and_in_unit_ball():
  a, b = bps_basis(), bps_basis()
  np.testing.assert_array_equal(a, b)
  assert a.shape == (NUM_BPS, 3) and np.all(np.linalg.norm(a, axis=1) <= 1.0)


def test_bps_is_the_nearest_distance_and_order_free():
  rng = np.random.default_rng(0)
  pts = rng.normal(size=(50, 3))
  c, r = pts.mean(0), float(np.linalg.norm(pts - pts.mean(0), axis=1).max())
  basis = bps_basis()
  f = bps_feature(pts, c, r, basis)
  brute = np.array([min(np.linalg.norm((p - c) / r - x) for p in pts) for x in basis])
  np.testing.assert_allclose(f, brute, atol=1e-12)
  np.testing.assert_allclose(bps_feature(pts[::-1], c, r, basis), f)


@pytest.mark.parametrize("name", ["procedural:3", "allegro", "shadow"])
def test_padding_and_links(name):
  hand = trojax.load_hand(name)
  f = hand.features
  n = int(f.mask.sum())
  assert f.mask.shape == (25,) and f.mask[:n].all() and not f.mask[n:].any()
  assert np.all(f.points[n:] == 0) and np.all(f.bps[n:] == 0)
  names = [hand.link_names[i] for i in f.link_index[:n]]
  assert len(set(names)) == n and all(not nm.endswith("_tip") or "allegro" in name for nm in names)
  # Points lie within the radius of the centroid, in the link frame.
  d = np.linalg.norm(f.points[:n] - f.centroid[:n, None], axis=-1)
  assert np.all(d <= f.radius[:n, None] + 1e-9)


def test_footprint_separates_allegros_same_shaped_fingers():
  """Allegro's index, middle and ring links share geometry (same BPS) but not the footprint."""
  hand = trojax.load_hand("allegro")
  f = hand.features
  row = {hand.link_names[i]: g for g, i in enumerate(f.link_index) if f.mask[g]}
  for k in range(4):  # the k-th link of each of the three long fingers
    g = [row[f"link_{k + 4 * finger}.0"] for finger in range(3)]
    for a, b in ((0, 1), (1, 2), (0, 2)):
      assert np.abs(f.bps[g[a]] - f.bps[g[b]]).max() < 0.05
      foot = np.concatenate([f.pos, f.kin], axis=1)
      assert np.abs(foot[g[a]] - foot[g[b]]).max() > 0.1
