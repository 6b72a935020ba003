"""Stage 2 (tabletop filtering) and the settle runner it uses, on CPU.

One MJX compile for the module (a blob dropped on the table, batch 8). References: C MuJoCo
(the same settle model stepped by mj_step; the clutter check's model for contact depths) and
constructed grasps (a procedural hand wrapping a box, moved through the table).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import trojax
from trojax.data.objects import scene_object
from trojax.data.tabletop import (TOLERANCE, drop, initial_poses, lowest_point, random_rotations, resting_poses,
                                  root_frame_links, snap, tabletop_filter)
from trojax.scene import EnvSpec, Scene, box
from trojax.sim.penetration import env_depth, hand_shapes, plane_depth
from trojax.sim.settle import SettleOptions, reference_settle, settler

from compiles import compile_events, compile_seconds
from simref import box_grasp, mujoco_env_depths

HAND = "procedural:1"
BLOB = "blob:7,0.05"
N_DROPS = 8


@pytest.fixture(scope="module")
def grasp():
  return box_grasp(HAND)


def test_penetration_depth_matches_mujoco(grasp):
  hand, desc = grasp["hand"], grasp["desc"]
  env = EnvSpec("shelf", (0.3, 0.4, 0.25, 0.015))
  shapes = hand_shapes(hand, desc)
  rng = np.random.default_rng(0)
  n = 120
  T = np.tile(np.eye(4), (n, 1, 1))
  T[:, :3, :3] = random_rotations(rng, n)
  T[:, :3, 3] = rng.uniform([-0.2, -0.25, -0.02], [0.2, 0.25, 0.3], (n, 3))
  q = rng.uniform(hand.lower, hand.upper, (n, hand.num_joints))
  links = root_frame_links(hand, q)

  def depth(t, u):
    Ts = T.copy()
    Ts[:, :3, 3] += t[:, None] * u
    return env_depth(shapes, Ts[:, None] @ links, env), Ts

  # Half the poses moved out (upward, away from everything) until the depth is a target in
  # (0.1, 4) mm: bisection on the translation, so that the shallow regime is well covered.
  u = rng.normal(size=(n, 3))
  u[:, 2] = np.abs(u[:, 2]) + 0.5
  u /= np.linalg.norm(u, axis=1, keepdims=True)
  target = rng.uniform(1e-4, 4e-3, n)
  lo, hi = np.zeros(n), np.ones(n)
  for _ in range(40):
    mid = (lo + hi) / 2
    deeper = depth(mid, u)[0] > target
    lo, hi = np.where(deeper, mid, lo), np.where(deeper, hi, mid)
  d0 = depth(np.zeros(n), u)[0]
  t = np.where((np.arange(n) % 2 == 0) & (d0 > target), hi, 0.0)
  mine, T = depth(t, u)
  ref = mujoco_env_depths(hand, desc, Scene.make(box_mesh(), env=env), T, q)
  # Shallow (the regime the 1-2 mm thresholds live in): the same depth. Deep (a capsule's axis
  # inside a 15 mm board), MuJoCo reports a contact point's depth, not the exact translation
  # needed, so there only: never less than MuJoCo.
  shallow = (ref > 1e-6) & (ref < 0.005) & (mine < 0.005)
  assert shallow.sum() >= 20  # the comparison below is not vacuous
  np.testing.assert_allclose(mine[shallow], ref[shallow], atol=2e-4)
  assert np.all(np.maximum(mine, 0) >= ref - 2e-4)
  assert np.all(ref[mine < -1e-4] == 0)  # clear by 0.1 mm: MuJoCo finds no penetration either


def box_mesh():
  return box((0.03, 0.03, 0.03))  # the check's model needs an object; only env contacts count here


def test_filter_rejects_grasps_through_the_table(grasp):
  hand, desc, T_obj, T_root, q = (grasp[k] for k in ("hand", "desc", "T_obj", "T_root", "q"))
  obj = scene_object(grasp["object_id"])
  T_or = np.linalg.inv(T_obj) @ T_root
  down, up = np.eye(4), np.eye(4)
  down[2, 3], up[2, 3] = -0.03, 0.03
  # Grasps in the object frame: as made, 3 cm lower in the world (palm edge 1.8 cm under the
  # table), 3 cm higher.
  grasps = np.stack([T_or, np.linalg.inv(T_obj) @ down @ T_root, np.linalg.inv(T_obj) @ up @ T_root])
  qs = np.stack([q, q, q])
  # Resting poses: as made (box on its face, palm vertical beside it), and turned so the palm
  # faces up under the box (every grasp then goes through the table).
  n = (T_root @ hand.T_root_palm)[:3, 2]
  axis = np.cross(n, [0.0, 0.0, 1.0])
  angle = np.arccos(np.clip(n[2], -1, 1))
  R = np.eye(4)
  R[:3, :3] = np.asarray(trojax.se3.rot_axis_angle(jnp.asarray(axis / np.linalg.norm(axis)), angle))
  poses = np.stack([snap(obj, T_obj)[0], snap(obj, R @ T_obj)[0]])
  rows = tabletop_filter(hand, grasps, qs, poses, description=desc, seed=0)
  assert sorted(zip(rows.pose_index.tolist(), rows.grasp_index.tolist())) == [(0, 0), (0, 2)]
  assert np.all(rows.penetration <= TOLERANCE)
  for k in range(len(rows)):  # the hand-object transform survives the yaw
    np.testing.assert_allclose(np.linalg.inv(rows.T_world_object[k]) @ rows.T_world_root[k],
                               grasps[rows.grasp_index[k]], atol=1e-9)
    p = poses[rows.pose_index[k]]
    np.testing.assert_allclose(rows.T_world_object[k][2], p[2], atol=1e-9)  # heights and tilt kept
    np.testing.assert_allclose(rows.T_world_object[k][:2, 3], p[:2, 3], atol=1e-9)
  # The rejected rows really penetrate: C MuJoCo's table contacts at the same wrist poses.
  T_all = np.stack([poses[p] @ grasps[g] for p in range(2) for g in range(3)])
  ref = mujoco_env_depths(hand, desc, Scene.make(box_mesh(), env="table"), T_all, np.tile(q, (6, 1)))
  mine = plane_depth(hand_shapes(hand, desc), T_all[:, None] @ root_frame_links(hand, np.tile(q, (6, 1))))
  kept = np.array([True, False, True, False, False, False])
  assert np.all(ref[~kept] > 0.002) and np.all(ref[kept] <= TOLERANCE)  # the check's 2 mm fails them
  np.testing.assert_allclose(np.maximum(mine, 0), ref, atol=1e-6)


@pytest.fixture(scope="module")
def drops():
  obj = scene_object(BLOB)
  T0 = initial_poses(obj, N_DROPS, seed=0)
  return obj, T0, drop(obj, T0)


def test_drops_come_to_rest_on_the_table(drops):
  obj, T0, res = drops
  assert res.T_world.shape == (N_DROPS, 1, 4, 4) and res.at_rest.shape == (N_DROPS, 1)
  start = lowest_point(obj, T0)
  assert np.all((start >= 0.01 - 1e-9) & (start <= 0.10 + 1e-9))
  assert res.at_rest.sum() >= N_DROPS - 1
  low = lowest_point(obj, res.T_world[res.at_rest[:, 0], 0])
  assert np.all(np.abs(low) < 1e-3)  # raw MJX rest: hull's lowest point within 1 mm of the table
  assert np.all(res.speed[res.at_rest] < 0.01) and np.all(res.spin[res.at_rest] < 0.2)


def test_resting_poses_are_stable_in_c_mujoco(drops):
  obj = drops[0]
  P = resting_poses(BLOB, num=N_DROPS, seed=0)
  assert P.shape[1:] == (4, 4) and N_DROPS - 1 <= len(P) <= N_DROPS
  np.testing.assert_allclose(lowest_point(obj, P), 0.0, atol=1e-12)
  com = P[:, :3, :3] @ obj.com + P[:, :3, 3]
  np.testing.assert_allclose(com[:, :2], 0.0, atol=1e-12)
  s = settler([obj], "table")
  for T in P:  # left alone in float64 C MuJoCo, a resting pose stays put
    out = reference_settle(s, T[None]).T_world[0, 0]
    assert np.linalg.norm(out[:3, 3] - T[:3, 3]) < 2e-3
    cos = (np.trace(out[:3, :3].T @ T[:3, :3]) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 2.0


def test_mjx_drop_matches_c_mujoco(drops):
  obj, _, res = drops
  rest = snap(obj, res.T_world[0, 0])[0]
  tilt = np.eye(4)  # lifted 3 cm and tilted 8 degrees: it falls back onto the same face
  c, s_ = np.cos(np.radians(8)), np.sin(np.radians(8))
  tilt[:3, :3] = [[1, 0, 0], [0, c, -s_], [0, s_, c]]
  T0 = tilt @ rest
  T0[2, 3] += 0.03 - lowest_point(obj, T0)[0]
  s = settler([obj], "table")
  mjx_out = s(np.tile(T0, (N_DROPS, 1, 1, 1)))  # the module's batch size: no new compile
  ref = reference_settle(s, T0[None])
  assert mjx_out.at_rest[0, 0] and ref.at_rest[0, 0]
  a, b = mjx_out.T_world[0, 0], ref.T_world[0, 0]
  assert abs(lowest_point(obj, a)[0]) < 1e-3 and abs(lowest_point(obj, b)[0]) < 1e-3
  assert np.linalg.norm(a[:3, 3] - b[:3, 3]) < 5e-3
  # The same face down (the object-frame direction that points down); the heading may drift
  # differently while it bounces.
  down_a, down_b = a[2, :3], b[2, :3]
  assert np.degrees(np.arccos(np.clip(down_a @ down_b, -1, 1))) < 2.0


def test_settle_reports_bodies_still_moving(drops):
  obj, T0, _ = drops
  high = T0.copy()
  high[:, 2, 3] += 0.5  # still falling after the single 0.25 s chunk allowed here
  s = settler([obj], "table", options=SettleOptions(min_time=0.25, max_time=0.25))
  res = s(high[:, None])
  assert not res.at_rest.any() and res.time == pytest.approx(0.25)
  assert np.all(res.speed > 1.0)  # about g t = 2.4 m/s


def test_a_settle_compiled_ahead_runs_without_compiling(drops):
  obj, T0, _ = drops
  s = settler([obj], "table", options=SettleOptions(min_time=0.25, max_time=0.25))
  s.compile(3)  # a batch size no other test uses
  with compile_events() as events:
    res = s(T0[:3, None])
  assert compile_seconds(events) < 0.5, events
  np.testing.assert_array_equal(res.T_world, s(T0[:3, None]).T_world)  # deterministic, as run
