"""trojax.sim.relax on the procedural hand's box grasp (CPU, C MuJoCo, no download): a palm sunk
into the box knocks the free box away under the force protocol, and backed off it holds; fingers
pressed past the clutter protocol's limit are opened just enough; a clean grasp is left alone."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

import trojax
from trojax.hand.library import load_description
from trojax.hand.model import joint_values
from trojax.scene import Scene
from trojax.sim import build_sim, closing_signs, protocol_targets, reference_check_grasps
from trojax.sim.build import SimOptions
from trojax.sim.grasps import close_until_contact, procedural_box_grasp
from trojax.sim.relax import MAX_DEPTH, OPENINGS, relax_scenes

HAND = "procedural:1"


@pytest.fixture(scope="module")
def grasp():
  hand, desc = trojax.load_hand(HAND), load_description(HAND)[0]
  mesh, T_obj, T_root = procedural_box_grasp(hand, desc)
  scene = Scene.single(mesh, T_obj)
  q = close_until_contact(hand, T_root, scene)
  approach = (T_root @ hand.T_root_palm)[:3, 2]
  return dict(hand=hand, desc=desc, scene=scene, T=T_root, q=q, approach=approach)


def _start_overlap(g, T, q) -> float:
  """Deepest hand-object overlap (m, 0 when apart) at the force protocol's start, by a contact
  scan of its own on a fresh copy of the compiled model (not relax's search)."""
  hand = g["hand"]
  sim = build_sim(hand, g["desc"], g["scene"], "force", SimOptions())
  start = protocol_targets(hand, q, closing_signs(hand))[0]
  m = copy.copy(sim.model)  # the Sim's own model stays as built
  m.body_pos[sim.root_body] = T[:3, 3]
  R = T[:3, :3]
  quat = np.zeros(4)
  mujoco.mju_mat2Quat(quat, R.reshape(-1))
  m.body_quat[sim.root_body] = quat
  d = mujoco.MjData(m)
  d.qpos[sim.hand_qpos] = np.asarray(joint_values(hand, start))[sim.hand_links]
  mujoco.mj_forward(m, d)
  hand_g, obj_g = set(map(int, sim.hand_geoms)), set(map(int, sim.object_geoms))
  depths = [-c.dist for c in d.contact[:d.ncon] if {int(c.geom1), int(c.geom2)} & hand_g
            and {int(c.geom1), int(c.geom2)} & obj_g]
  return max([0.0] + depths)


def test_a_sunk_palm_is_backed_off_and_the_grasp_then_holds(grasp):
  """Palm pushed 2 and 4 mm into the box along the approach axis: as given, the overlap at the
  start kicks the free box away (it ends metres off); relaxed, nothing overlaps at the start, the
  wrist moved back along the approach axis, and the force protocol holds."""
  Ts = []
  for sink in (0.002, 0.004):
    T = grasp["T"].copy()
    T[:3, 3] += sink * grasp["approach"]
    Ts.append(T)
  Ts, Qs = np.stack(Ts), np.stack([grasp["q"]] * 2)
  hand, scene = grasp["hand"], grasp["scene"]
  assert all(_start_overlap(grasp, T, grasp["q"]) > 5e-4 for T in Ts)
  before = reference_check_grasps(hand, scene, Ts, Qs)
  assert not before.success.any() and (before.displacement > 0.5).all(), before.summary()
  (T2, Q2, shift), = relax_scenes(hand, [(scene, Ts, Qs)])
  np.testing.assert_array_equal(Q2, Qs)  # fingers within MAX_DEPTH already: only the wrist moves
  moved = T2[:, :3, 3] - Ts[:, :3, 3]
  np.testing.assert_allclose(np.linalg.norm(moved, axis=-1), shift, rtol=1e-12)
  assert (moved @ -grasp["approach"] > 0.95 * shift).all()  # back along the approach axis
  assert shift[1] > shift[0] + 1.5e-3  # deeper sink, longer way back
  np.testing.assert_array_equal(T2[:, :3, :3], Ts[:, :3, :3])
  assert all(_start_overlap(grasp, T, q) == 0.0 for T, q in zip(T2, Q2))
  after = reference_check_grasps(hand, scene, T2, Q2)
  assert after.success.all(), after.summary()


def test_pressed_fingers_open_by_the_smallest_step(grasp):
  """Fingers driven 30% further toward their closing limits sink more than the clutter protocol's
  5 mm into the box; relaxed, the deepest overlap at the grasp is at most MAX_DEPTH, q moved only
  toward the opening limits, and the next smaller opening step would not have been enough."""
  hand, scene = grasp["hand"], grasp["scene"]
  signs = closing_signs(hand)
  moving = signs != 0
  close_limit = np.where(signs > 0, hand.upper, hand.lower)
  open_limit = np.where(signs > 0, hand.lower, hand.upper)
  q = grasp["q"] + 0.3 * (close_limit - grasp["q"]) * moving
  assert reference_check_grasps(hand, scene, grasp["T"][None], q[None]).penetration_object[0] > 0.005
  (_, Q2, _), = relax_scenes(hand, [(scene, grasp["T"][None], q[None])])
  step = (Q2[0] - q)[moving] / (open_limit - q)[moving]
  np.testing.assert_allclose(step, step[0], rtol=1e-9)  # one fraction toward the opening limits
  k = OPENINGS.index(min(OPENINGS, key=lambda f: abs(f - step[0])))
  assert k > 0 and abs(OPENINGS[k] - step[0]) < 1e-9
  assert np.array_equal(Q2[0][~moving], q[~moving])
  assert (Q2[0] >= hand.lower).all() and (Q2[0] <= hand.upper).all()
  pen = lambda qq: reference_check_grasps(hand, scene, grasp["T"][None], qq[None]).penetration_object[0]
  assert pen(Q2[0]) <= MAX_DEPTH
  assert pen(q + OPENINGS[k - 1] * (open_limit - q) * moving) > MAX_DEPTH


def test_a_clean_grasp_is_unchanged(grasp):
  hand, scene = grasp["hand"], grasp["scene"]
  assert _start_overlap(grasp, grasp["T"], grasp["q"]) == 0.0
  (T2, Q2, shift), = relax_scenes(hand, [(scene, grasp["T"][None], grasp["q"][None])])
  np.testing.assert_array_equal(T2[0], grasp["T"])
  np.testing.assert_array_equal(Q2[0], grasp["q"])
  assert shift[0] == 0.0


def test_workers_give_the_same_grasps_as_one_process(grasp):
  """Over two spawned processes (stage 1's --check-workers), in two scenes of different sizes so
  that chunks split them: the same poses and joint values, bit for bit, in the jobs' order."""
  hand, scene = grasp["hand"], grasp["scene"]
  rng = np.random.default_rng(0)
  jobs = []
  for n in (5, 3):
    Ts = np.stack([grasp["T"]] * n)
    Ts[:, :3, 3] += rng.uniform(0.0, 0.004, (n, 1)) * grasp["approach"]  # sunk 0-4 mm
    signs = closing_signs(hand)
    close_limit = np.where(signs > 0, hand.upper, hand.lower)
    Qs = grasp["q"] + rng.uniform(0.0, 0.3, (n, 1)) * (close_limit - grasp["q"]) * (signs != 0)
    jobs.append((scene, Ts, Qs))
  one = relax_scenes(hand, jobs)
  two = relax_scenes(hand, jobs, workers=2)
  assert sum(int((s > 0).sum()) for *_, s in one) >= 4  # most were moved: the comparison has content
  for a, b in zip(one, two, strict=True):
    for x, y in zip(a, b):
      np.testing.assert_array_equal(x, y)
  with pytest.raises(trojax.TrojaxError, match="workers"):
    relax_scenes(hand, jobs, workers=0)


def test_for_the_clutter_check_the_wrist_also_backs_off_the_table(grasp):
  """The box on a table, the hand lowered 16 mm: its lower edge is 5 mm into the table, which the
  clutter protocol fails at once (penetration_env, 2 mm). Relaxed for the force protocol (the
  object alone) it stays more than 2 mm in; relaxed for the clutter protocol the wrist rises off
  the table by about that depth and the table no longer stops the check."""
  from trojax.sim.check import REASONS

  hand = grasp["hand"]
  mesh, T_obj, _ = procedural_box_grasp(hand, grasp["desc"])
  scene = Scene.make(mesh, T_obj, env="table")
  T = grasp["T"].copy()
  T[2, 3] -= 0.016
  q = grasp["q"][None]
  check = lambda T, q: reference_check_grasps(hand, scene, T, q, protocol="clutter")
  before = check(T[None], q)
  assert REASONS[int(before.reason[0])] == "penetration_env" and before.penetration_env[0] > 0.004
  (Tf, Qf, _), = relax_scenes(hand, [(scene, T[None], q)])
  assert check(Tf, Qf).penetration_env[0] > 0.002
  (Tc, Qc, shift), = relax_scenes(hand, [(scene, T[None], q)], protocol="clutter")
  after = check(Tc, Qc)
  assert after.penetration_env[0] == 0.0 and REASONS[int(after.reason[0])] != "penetration_env"
  assert after.penetration_object[0] <= 0.005
  moved = Tc[0, :3, 3] - T[:3, 3]
  assert moved[2] > 0.95 * shift[0] and shift[0] > before.penetration_env[0]  # up, off the table
  np.testing.assert_array_equal(Tc[0, :3, :3], T[:3, :3])
  with pytest.raises(trojax.TrojaxError, match="protocol"):
    relax_scenes(hand, [(scene, T[None], q)], protocol="lift")
