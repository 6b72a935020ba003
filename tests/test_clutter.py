"""Stage 3 (cluttered scenes) on CPU: a procedural hand wrapping a box, 15 primitive obstacles,
all three environment kinds, two seeds each, two grasps per call (one MJX compile per kind).

References independent of trojax.scene.clutter's own geometry: the forbidden region rebuilt
from random surface samples (scipy's hull), obstacles as samples of their real meshes, the
clutter check's C MuJoCo model for hand/arm penetration, C MuJoCo for the settled state.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull, Delaunay

import trojax
from trojax.data.objects import primitive_id, scene_object
from trojax.scene import EnvSpec
from trojax.scene.clutter import (BOX_SIDE, BOX_WALL, KINDS, SHELF_DEPTH, SHELF_HEIGHT, SHELF_LENGTH, TABLE_SIDE,
                                  ClutterOptions, build_scenes, hull2d, interior, polygon_gap, valid_obstacles)
from trojax.sim.build import arm_capsule
from trojax.sim.check import MAX_PEN_ENV, _default_signs
from trojax.sim.closing import protocol_targets
from trojax.sim.grasps import sim_link_points
from trojax.sim.settle import SettleOptions, reference_settle, settler

from simref import box_grasp, mujoco_env_depths

HAND = "procedural:1"
SEEDS = (0, 1)
B = 2
K = 15


@pytest.fixture(scope="module")
def grasp():
  return box_grasp(HAND)


@pytest.fixture(scope="module")
def scenes(grasp):
  g = grasp
  out = {}
  rows = (np.stack([g["T_obj"]] * B), np.stack([g["T_root"]] * B), np.stack([g["q"]] * B))
  for kind in KINDS:
    for seed in SEEDS:
      out[kind, seed] = build_scenes(g["hand"], g["object_id"], *rows, kind=kind, num_obstacles=K,
                                     seed=seed, description=g["desc"])
  # Obstacles released in a tight ring (3-5 cm spread) around the target: many tumble toward the
  # forbidden region, so its filter has work to do (same structure as the tables: no compile).
  out["tight", 2] = build_scenes(g["hand"], g["object_id"], *rows, kind="table", num_obstacles=K, seed=2,
                                 description=g["desc"], options=ClutterOptions(spread=(0.03, 0.05)))
  return out


def _all(scenes):
  return [s for rows in scenes.values() for s in rows]


def test_every_row_gets_a_scene_in_range(scenes, grasp):
  for (kind, seed), rows in scenes.items():
    if kind == "tight":
      assert all(s is not None and len(s.obstacle_ids) >= 1 for s in rows)
      continue
    assert len(rows) == B and all(s is not None for s in rows)
    d = rows[0].env.dims
    assert rows[0].env.kind == kind and rows[1].env == rows[0].env  # one template per call
    if kind == "table":
      assert TABLE_SIDE[0] <= d[0] == d[1] <= TABLE_SIDE[1]
    elif kind == "shelf":
      assert SHELF_DEPTH[0] <= d[0] <= SHELF_DEPTH[1] and SHELF_LENGTH[0] <= d[1] <= SHELF_LENGTH[1]
      assert SHELF_HEIGHT[0] <= d[2] <= SHELF_HEIGHT[1]
    else:
      assert BOX_SIDE[0] <= d[0] == d[1] <= BOX_SIDE[1] and BOX_WALL[0] <= d[2] <= BOX_WALL[1]
    for b, s in enumerate(rows):
      assert s.row == b and s.object_id == grasp["object_id"]
      assert 5 <= len(s.obstacle_ids) <= K and s.T_world_obstacles.shape == (len(s.obstacle_ids), 4, 4)
      # The hand-object transform is the row's.
      np.testing.assert_allclose(np.linalg.inv(s.T_world_object) @ s.T_world_root,
                                 np.linalg.inv(grasp["T_obj"]) @ grasp["T_root"], atol=1e-9)
      assert abs(s.T_world_object[2, 3] - grasp["T_obj"][2, 3]) < 1e-9  # still on the support
    assert not np.allclose(rows[0].T_world_obstacles[:3], rows[1].T_world_obstacles[:3])


def _samples(object_id, T, n=400, seed=0):
  p, _ = trimesh.sample.sample_surface(scene_object(object_id).mesh, n, seed=seed)
  return np.asarray(p) @ T[:3, :3].T + T[:3, 3]


def _independent_region(grasp, s):
  """Delaunay of the 2-D hull of random surface samples: target, hand at q and at the check's
  open start pose, arm capsule."""
  hand, desc = grasp["hand"], grasp["desc"]
  links, pts = sim_link_points(hand, desc, 64)
  start = np.asarray(protocol_targets(hand, s.q, _default_signs(hand))[0])
  cloud = [_samples(s.object_id, s.T_world_object)]
  for q in (s.q, start):
    T = np.asarray(trojax.forward_kinematics(hand, s.T_world_root, q))[links]
    cloud.append((np.einsum("gij,gnj->gni", T[:, :3, :3], pts) + T[:, None, :3, 3]).reshape(-1, 3))
  p0, p1, r = arm_capsule(hand, desc)
  arm = trimesh.creation.capsule(height=float(np.linalg.norm(p1 - p0)), radius=r)
  a, _ = trimesh.sample.sample_surface(arm, 300, seed=1)
  z = (p1 - p0) / np.linalg.norm(p1 - p0)
  x = np.cross(z, [1.0, 0, 0])
  x /= np.linalg.norm(x)
  R = np.stack([x, np.cross(z, x), z], 1)
  a = a @ R.T + (p0 + p1) / 2
  cloud.append(a @ s.T_world_root[:3, :3].T + s.T_world_root[:3, 3])
  xy = np.concatenate(cloud)[:, :2]
  return Delaunay(xy[ConvexHull(xy).vertices])


def test_no_obstacle_in_the_forbidden_region(scenes, grasp):
  for s in _all(scenes):
    region = _independent_region(grasp, s)
    own = Delaunay(s.forbidden)
    assert np.all(own.find_simplex(_samples(s.object_id, s.T_world_object)[:, :2]) >= 0)
    for oid, T in zip(s.obstacle_ids, s.T_world_obstacles):
      xy = _samples(oid, T)[:, :2]
      assert np.all(region.find_simplex(xy) < 0), (s.env.kind, oid)
      assert np.all(own.find_simplex(xy) < 0)


def test_no_obstacle_outside_the_environment(scenes):
  for s in _all(scenes):
    lo, hi, ceiling = interior(s.env)
    for oid, T in zip(s.obstacle_ids, s.T_world_obstacles):
      p = _samples(oid, T)
      assert np.all(p[:, :2] >= lo - 2e-3) and np.all(p[:, :2] <= hi + 2e-3), (s.env.kind, oid)
      assert p[:, 2].min() > -0.01 and p[:, 2].max() < ceiling + 2e-3


def test_hand_and_arm_clear_of_environment_in_the_check(scenes, grasp):
  """The clutter check's own model (obstacles as environment) finds no penetration > 2 mm."""
  hand, desc = grasp["hand"], grasp["desc"]
  for s in [rows[0] for rows in scenes.values()]:
    scene = s.scene()
    assert len(scene.obstacles) == len(s.obstacle_ids) and scene.env == s.env
    assert scene.object_points.shape == (512, 3) and scene.env_points.shape == (2048, 3)
    assert mujoco_env_depths(hand, desc, scene, [s.T_world_root], [s.q])[0] <= MAX_PEN_ENV, s.env.kind


def test_settled_obstacles_stay_put_in_c_mujoco(scenes):
  """The kept obstacles around the static target are a rest state of float64 C MuJoCo too."""
  for kind in KINDS:
    s = scenes[kind, 0][0]
    assert len(s.obstacle_ids) >= 5
    objs = [scene_object(i) for i in s.obstacle_ids]
    st = settler(objs, s.env, [scene_object(s.object_id)], SettleOptions(geometry="box"))
    out = reference_settle(st, s.T_world_obstacles, s.T_world_object[None]).T_world[0]
    moved = np.linalg.norm(out[:, :3, 3] - s.T_world_obstacles[:, :3, 3], axis=1)
    assert np.sum(moved > 5e-3) <= 1, (kind, moved.round(4))


def test_polygon_helpers():
  rng = np.random.default_rng(0)
  for _ in range(20):
    p = rng.normal(size=(30, 2))
    h = hull2d(p)
    ref = p[ConvexHull(p).vertices]
    assert len(h) == len(ref) and {tuple(v) for v in h.round(12)} == {tuple(v) for v in ref.round(12)}
    e1, e2 = np.roll(h, -1, 0) - h, np.roll(h, -2, 0) - np.roll(h, -1, 0)
    assert np.all(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0)  # counter-clockwise
    shift = rng.normal(size=2) * 3
    other = hull2d(rng.normal(size=(30, 2)) + shift)
    # Overlap by dense sampling: any sample of one polygon inside the other.
    t = Delaunay(other)
    w = rng.dirichlet(np.ones(len(h)), 4000) @ h
    overlap = (t.find_simplex(w) >= 0).any() or (Delaunay(h).find_simplex(other) >= 0).any()
    gap = polygon_gap(h, other)
    assert (gap <= 0) == overlap or abs(gap) < 1e-2


def test_footprint_test_is_not_the_centre():
  """Constructed: a 6 cm cube whose centre is outside the region but one corner in it, one
  clear of it, one hanging 1 cm over the table's edge, one on the shelf's top board."""
  region = np.array([[0.0, 0.0], [0.1, 0.0], [0.1, 0.1], [0.0, 0.1]])
  cube = primitive_id("box", 0.06, 0.06, 0.06)

  def at(x, y, z=0.03, yaw=0.0):
    T = np.eye(4)
    c, s_ = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s_], [s_, c]]
    T[:3, 3] = (x, y, z)
    return T

  # Turned 45 degrees, its corner reaches 4.24 cm from its centre: 3.5 cm from the region's
  # edge, the centre is out and the corner in; at 5 cm, all of it is out.
  poses = np.stack([at(0.135, 0.05, yaw=np.pi / 4), at(0.15, 0.05, yaw=np.pi / 4), at(0.38, -0.2), at(-0.2, -0.2)])
  table = EnvSpec("table", (0.8, 0.8))
  assert valid_obstacles(poses, [cube] * 4, region, table).tolist() == [False, True, False, True]
  shelf = EnvSpec("shelf", (0.3, 0.8, 0.35, 0.02))
  up = np.stack([at(-0.05, 0.2), at(-0.05, 0.2, z=0.35 + 0.02 + 0.03), at(-0.16, 0.2)])
  assert valid_obstacles(up, [cube] * 3, region, shelf).tolist() == [True, False, False]
