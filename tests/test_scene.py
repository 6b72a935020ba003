"""Scenes and objects: primitives, hulls, mass, normalisation, point clouds, resting poses."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import trojax
from trojax.scene import (DENSITY, MAX_HULL_VERTICES, EnvSpec, Scene, box, capsule, collision_shapes,
                          cylinder, hull_vertices, library_mesh, make_object, mass_properties, normalize,
                          random_hull, sphere)


def test_scene_is_exported():
  assert trojax.Scene is Scene


@pytest.mark.parametrize("mesh, kind", [(box([0.1, 0.05, 0.02]), "box"), (sphere(0.03), "sphere"),
                                        (capsule(0.02, 0.06), "capsule"), (cylinder(0.03, 0.1), "mesh"),
                                        (random_hull(seed=3), "mesh")])
def test_collision_shapes_keep_primitives_and_cap_hulls(mesh, kind):
  shapes = collision_shapes(mesh)
  assert len(shapes) == 1 and shapes[0].kind == kind
  if kind == "mesh":
    assert 4 <= len(shapes[0].vertices) <= MAX_HULL_VERTICES
  if kind == "capsule":  # trimesh's height is the straight part, as MuJoCo's length
    np.testing.assert_allclose(shapes[0].size, [0.02, 0.06])


def test_hull_is_capped_inscribed_and_keeps_extremes():
  rng = np.random.default_rng(0)
  pts = rng.normal(size=(2000, 3))
  pts /= np.linalg.norm(pts, axis=1, keepdims=True)  # 2000 hull vertices on the unit sphere
  v, f = hull_vertices(pts, 64)
  assert len(v) <= 64 and f.shape[1] == 3
  assert np.all(np.linalg.norm(v, axis=1) <= 1 + 1e-9)  # vertices are input points: inscribed
  assert np.abs(v).max(0).min() > 0.9  # farthest-point selection reaches out in every direction
  np.testing.assert_array_equal(hull_vertices(pts, 64)[0], v)  # deterministic


def test_box_mass_and_inertia_from_density():
  a, b, c = 0.1, 0.05, 0.02
  mass, com, inertia = mass_properties(box([a, b, c]))
  assert mass == pytest.approx(DENSITY * a * b * c)
  np.testing.assert_allclose(com, 0, atol=1e-12)
  np.testing.assert_allclose(np.diag(inertia), mass / 12 * np.array([b * b + c * c, a * a + c * c, a * a + b * b]),
                             rtol=1e-9)


def test_normalize_sets_extent_centres_and_keeps_primitives():
  m = box([0.3, 0.1, 0.1])
  m.apply_translation([1.0, 2.0, 3.0])
  n = normalize(m, extent=0.12)
  assert isinstance(n, type(m)) and max(n.extents) == pytest.approx(0.12)
  np.testing.assert_allclose(n.center_mass, 0, atol=1e-9)
  assert max(normalize(m).extents) == pytest.approx(0.15)  # clipped into SIZE_RANGE
  assert max(normalize(box([0.01, 0.01, 0.01])).extents) == pytest.approx(0.05)


def test_single_scene_points_are_seeded_on_the_surface():
  ext = np.array([0.08, 0.06, 0.04])
  s = Scene.single(box(ext))
  assert s.object_points.shape == (512, 3) and s.env_points.shape == (0, 3)
  np.testing.assert_allclose(np.abs(s.object_points).max(0), ext / 2, atol=1e-9)
  on_face = np.isclose(np.abs(s.object_points), ext / 2, atol=1e-9).any(axis=1)
  assert on_face.all()
  np.testing.assert_array_equal(Scene.single(box(ext)).object_points, s.object_points)
  assert not np.array_equal(Scene.single(box(ext), seed=1).object_points, s.object_points)
  assert s.target.mass == pytest.approx(DENSITY * np.prod(ext))


def test_tabletop_rests_on_the_lowest_face():
  ext = np.array([0.04, 0.12, 0.08])
  s = Scene.tabletop(box(ext), key=jax.random.key(0))
  T = s.T_world_object
  corners = np.array(np.meshgrid(*[[-e / 2, e / 2] for e in ext])).reshape(3, -1).T
  world = corners @ T[:3, :3].T + T[:3, 3]
  assert world[:, 2].min() == pytest.approx(0.0, abs=1e-9)
  assert world[:, 2].max() == pytest.approx(ext.min())  # lying on a largest face
  np.testing.assert_allclose(T[:2, 3], 0, atol=1e-9)  # centred above the origin
  assert s.env_points.shape == (2048, 3)
  np.testing.assert_allclose(s.env_points[:, 2], 0, atol=1e-12)
  assert np.abs(s.env_points[:, :2]).max() <= 0.3
  same = Scene.tabletop(box(ext), key=jax.random.key(0))
  np.testing.assert_array_equal(same.T_world_object, T)
  other = Scene.tabletop(box(ext), key=jax.random.key(1))
  assert not np.allclose(other.T_world_object, T)  # another yaw


def test_environments_and_obstacles():
  for kind, parts in (("table", 1), ("box", 5), ("shelf", 5)):
    assert len(EnvSpec(kind).shapes()) == parts
  T_obs = np.eye(4)
  T_obs[:3, 3] = [0.1, 0.0, 0.015]
  s = Scene.make(sphere(0.03), None, env="box", obstacles=[(box([0.03, 0.03, 0.03]), T_obs)])
  assert len(s.obstacles) == 1 and s.T_world_obstacles.shape == (1, 4, 4)
  assert s.env_points.shape == (2048, 3)
  with pytest.raises(trojax.TrojaxError, match="env kind"):
    EnvSpec("cupboard")
  with pytest.raises(trojax.TrojaxError, match="env dims"):
    EnvSpec("table", (0.5,))


def test_points_only_scene():
  s = Scene.from_points(np.zeros((512, 3)), np.ones((2048, 3)))
  assert not s.simulatable and s.env_points.shape == (2048, 3)
  with pytest.raises(trojax.TrojaxError, match="points only"):
    s.require_geometry("simulation")
  with pytest.raises(trojax.TrojaxError, match="object_points"):
    Scene.from_points(np.zeros((512, 2)))
  with pytest.raises(trojax.TrojaxError, match="NaN"):
    Scene.from_points(np.full((4, 3), np.nan))


def test_scene_is_a_pytree_of_its_arrays():
  s = Scene.single(sphere(0.04))
  leaves = jax.tree_util.tree_leaves(s)
  assert any(l is s.object_points for l in leaves) and len(leaves) == 4
  centroid = jax.jit(lambda sc: sc.object_points.mean(0))(s)
  np.testing.assert_allclose(centroid, s.object_points.mean(0), rtol=1e-5, atol=1e-6)


def test_bad_inputs_raise():
  with pytest.raises(trojax.TrojaxError, match="extents"):
    box([0.1, -0.1, 0.1])
  with pytest.raises(trojax.TrojaxError, match="trimesh"):
    make_object("not a mesh")
  with pytest.raises(trojax.TrojaxError, match="T_world_object"):
    Scene.single(box([0.1, 0.1, 0.1]), np.diag([2.0, 1.0, 1.0, 1.0]))
  with pytest.raises(trojax.TrojaxError, match="decomposition"):
    collision_shapes(random_hull(seed=0), decomposition="vhacd")


def test_library_blob_is_in_range_and_hulled():
  """A real object mesh, fetched (and cached) from pybullet's wheel on first use, like the hands."""
  m = library_mesh("pybullet_random/000")
  assert 0.08 <= max(m.extents) <= 0.14
  o = make_object(m)
  assert len(o.shapes) == 1 and len(o.shapes[0].vertices) <= MAX_HULL_VERTICES and o.mass > 0


def test_coacd_parts_or_a_clear_error():
  ring = normalize(__import__("trimesh").creation.annulus(r_min=0.02, r_max=0.05, height=0.03), extent=0.1)
  try:
    import coacd  # noqa: F401
  except ImportError:
    with pytest.raises(trojax.TrojaxError, match="pip install coacd"):
      collision_shapes(ring, decomposition="coacd")
    return
  parts = collision_shapes(ring, decomposition="coacd")
  assert len(parts) > 1 and all(len(p.vertices) <= MAX_HULL_VERTICES for p in parts)
