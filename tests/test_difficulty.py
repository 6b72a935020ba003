"""Difficulty scores (supplementary B.2): eq. 4 against a float64 hand computation, ranges,
monotonicity as an obstacle approaches, D_obj's cases, the support exclusion and the Fig. 2 CLI."""

from __future__ import annotations

import numpy as np
import pytest

from trojax.errors import TrojaxError
from trojax.scene import Scene, box
from trojax.scene.difficulty import (ALPHA, R_MAX, SIGMA, d_avg, d_env, d_env_enc, d_env_prox, d_obj, main,
                                     plot_histograms, read_columns, scene_difficulty, support_mask)


def _sphere(rng, n, r, c):
  p = rng.normal(size=(n, 3))
  return r * p / np.linalg.norm(p, axis=1, keepdims=True) + np.asarray(c, np.float64)


@pytest.fixture(scope="module")
def clouds():
  rng = np.random.default_rng(0)
  obj = _sphere(rng, 512, 0.04, [0.0, 0.0, 0.05])
  blob = _sphere(rng, 4000, 0.03, [0.0, 0.0, 0.0])
  d = rng.normal(size=3)
  return obj, blob, d / np.linalg.norm(d)


def _prox_by_hand(obj, env, sigma, r_max):
  """Eq. 4 in plain float64 loops: the nearest pair among env points within r_max of the centre."""
  c = obj.mean(0)
  best = np.inf
  for q in env:
    if np.sqrt(np.sum((q - c) ** 2)) <= r_max:
      best = min(best, float(np.sqrt(np.sum((obj - q) ** 2, axis=1)).min()))
  if not np.isfinite(best):
    return 0.0
  return max(0.0, (np.exp(-best / sigma) - np.exp(-r_max / sigma)) / (1 - np.exp(-r_max / sigma)))


def test_prox_equals_eq4_by_hand(clouds):
  obj, blob, d = clouds
  rng = np.random.default_rng(1)
  for dist, sigma, r_max in ((0.09, SIGMA, R_MAX), (0.15, 0.03, 0.25), (0.3, SIGMA, R_MAX), (0.072, 0.1, 0.15)):
    env = np.concatenate([blob[::10] + obj.mean(0) + dist * d, rng.uniform(-1, 1, (50, 3))])
    got = float(d_env_prox(obj, env, sigma=sigma, r_max=r_max))
    want = _prox_by_hand(obj, env, sigma, r_max)
    assert got == pytest.approx(want, abs=1e-12)
  assert np.asarray(d_env_prox(obj, env)).dtype == np.float64


def test_terms_lie_in_unit_interval():
  rng = np.random.default_rng(2)
  for _ in range(20):
    obj = rng.normal(0, 0.03, (64, 3))
    env = rng.normal(0, rng.uniform(0.02, 0.5), (200, 3))  # one shape: one compile per jnp op
    p, e = float(d_env_prox(obj, env)), float(d_env_enc(obj, env))
    de = float(d_env(p, e))
    da = float(d_avg(d_obj((int(rng.integers(1, 100)), None), 100), de))
    for v in (p, e, de, da):
      assert 0.0 <= v <= 1.0
  empty = np.zeros((0, 3))
  assert float(d_env_prox(obj, empty)) == 0.0 and float(d_env_enc(obj, empty)) == 0.0
  touching = np.zeros((1, 3))  # an env point on the object: the largest proximity
  assert float(d_env_prox(touching, touching)) == pytest.approx(1.0)


def test_scores_grow_as_an_obstacle_approaches(clouds):
  obj, blob, d = clouds
  c = obj.mean(0)
  prox, enc = [], []
  dists = np.linspace(0.35, 0.075, 24)  # blob centre from the object centre; surfaces touch at 0.07
  for dist in dists:
    env = blob + c + dist * d
    prox.append(float(d_env_prox(obj, env)))
    enc.append(float(d_env_enc(obj, env)))
  prox, enc = np.array(prox), np.array(enc)
  assert np.all(np.diff(prox) >= 0) and np.all(np.diff(enc) >= 0)  # weakly, everywhere
  inside = dists - 0.03 <= R_MAX  # some blob points within r_max: d_min < r_max, so strictly
  assert np.all(np.diff(prox[inside]) > 0)
  assert np.all(prox[~inside] == 0) and np.all(enc[~inside] == 0)
  assert enc[-1] > enc[inside][0] > 0  # more bins once it is near


def test_scene_scores_and_support_exclusion():
  target = box((0.05, 0.05, 0.05))
  T = np.eye(4)
  T[2, 3] = 0.025
  values = []
  for x in (0.30, 0.12, 0.06):
    To = np.eye(4)
    To[:3, 3] = (x, 0.0, 0.02)
    s = Scene.make(target, T, env="table", obstacles=[(box((0.04, 0.04, 0.04)), To)], seed=3)
    values.append(scene_difficulty(s))
  prox = [v["D_env_prox"] for v in values]
  enc = [v["D_env_enc"] for v in values]
  assert prox[0] < prox[1] < prox[2] and enc[0] <= enc[1] <= enc[2] and enc[0] < enc[2]
  assert all(v["D_env"] == pytest.approx(ALPHA * v["D_env_prox"] + (1 - ALPHA) * v["D_env_enc"]) for v in values)
  # With the table counted as environment the object touches it: proximity ~1 whatever the clutter.
  s = Scene.make(target, T, env="table", seed=3)
  assert float(d_env_prox(s.object_points, s.env_points)) > 0.9
  assert scene_difficulty(s)["D_env_prox"] == 0.0 and scene_difficulty(s)["D_env_enc"] == 0.0
  assert not np.asarray(support_mask(s.env_points)).any()


def test_d_obj():
  assert d_obj(None, 1000) == 1.0 and d_obj((None, None), 1000) == 1.0
  assert d_obj((300, None), 1000) == pytest.approx(0.3)
  assert d_obj((300, 120), 1000) == pytest.approx(0.12)
  assert d_obj((0, None), 1000) == pytest.approx(1e-3)  # clipped into (0, 1]
  assert d_obj((5000, 4000), 1000) == 1.0
  with pytest.raises(TrojaxError, match="budget"):
    d_obj((1, 2), 0)
  assert float(d_avg(0.2, 0.6)) == pytest.approx(0.4)


def test_histograms_cli(tmp_path):
  rng = np.random.default_rng(4)
  (tmp_path / "data" / "sub").mkdir(parents=True)
  for i, folder in enumerate(("data", "data/sub")):
    cols = {c: rng.uniform(0, 1, 50) for c in ("D_obj", "D_env", "D_avg")}
    np.savez(tmp_path / folder / f"shard{i}.npz", **cols, other=np.arange(50))
  assert read_columns([tmp_path / "data"])["D_obj"].shape == (100,)
  out = tmp_path / "fig2.png"
  assert main(["histograms", str(tmp_path / "data"), "--out", str(out)]) == 0
  import matplotlib.image

  img = matplotlib.image.imread(out)
  assert img.ndim == 3 and img.shape[1] > img.shape[0] > 100
  np.savez(tmp_path / "bad.npz", D_obj=np.zeros(3))
  assert main(["histograms", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "x.png")]) == 2
  assert not (tmp_path / "x.png").exists()
  with pytest.raises(TrojaxError, match="nothing"):
    plot_histograms({}, tmp_path / "y.png")
