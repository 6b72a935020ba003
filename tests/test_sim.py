"""The MJX grasp check on a procedural hand wrapping a box (CPU, no download).

Two compiled programs for the whole module (force and clutter, batch 4): every check call below
uses batch_size=4, so grasps checked one by one reuse them.
"""

from __future__ import annotations

import jax
import mujoco
import numpy as np
import pytest

import trojax
from trojax.hand.library import load_description
from trojax.scene import Scene, box, random_hull
from trojax.sim import (REASONS, build_sim, check_grasps, closing_signs, diversity_pca, diversity_std,
                        mjcf, protocol_targets, reference_check, reference_check_grasps,
                        reference_check_scenes)
from trojax.sim.build import fit_primitive
from trojax.sim.check import (DISPLACED, MAX_DISPLACEMENT, NOT_LIFTED, PENETRATION_ENV, SUCCESS, MAX_PEN_ENV,
                              reference_step_timers, reference_travel_by_pull)
from trojax.sim.grasps import close_until_contact, procedural_box_grasp, with_controls

from compiles import compile_events, compile_seconds

HAND = "procedural:1"  # 3 fingers, capsules and boxes, one mimic joint
B = 4


@pytest.fixture(scope="module")
def setup():
  hand, desc = trojax.load_hand(HAND), load_description(HAND)[0]
  mesh, T_obj, T_root = procedural_box_grasp(hand, desc)
  single, table = Scene.single(mesh, T_obj), Scene.make(mesh, T_obj, env="table")
  q = close_until_contact(hand, T_root, single)
  # The grasp; fingers open; 20 cm back along the approach axis; 1.5 cm down (the palm's lower
  # edge 3.5 mm into the table).
  T, Q = with_controls(hand, T_root, q)
  return dict(hand=hand, desc=desc, single=single, table=table, T=T, q=Q)


@pytest.fixture(scope="module")
def force(setup):
  return check_grasps(setup["hand"], setup["single"], setup["T"], setup["q"], protocol="force", batch_size=B)


@pytest.fixture(scope="module")
def clutter(setup):
  return check_grasps(setup["hand"], setup["table"], setup["T"], setup["q"], protocol="clutter", batch_size=B)


def test_grasp_closes_onto_the_box(setup):
  hand, q = setup["hand"], setup["q"][0]
  signs = closing_signs(hand)
  limit = np.where(signs > 0, hand.upper, hand.lower)
  stopped = {n.split("_")[0] for n, s, d in zip(hand.joint_names, signs, np.abs(q - limit)) if s and d > 1e-3}
  assert len(stopped) >= 2  # at least two fingers stopped on the box before their limits


def test_force_protocol(force):
  r = np.asarray(force.reason)
  assert r[0] == SUCCESS and bool(force.success[0])
  assert float(force.displacement[0]) < 0.02 and int(force.contacts[0]) >= 2
  assert r[1] == DISPLACED and r[2] == DISPLACED  # fingers open; hand 20 cm away
  assert int(force.contacts[2]) == 0 and float(force.displacement[2]) > 0.2
  assert np.all(np.asarray(force.penetration_env) == 0)  # no environment in this protocol
  assert force.names == REASONS and force.displacement.dtype == np.float32


def test_clutter_protocol(clutter):
  r = np.asarray(clutter.reason)
  assert r[0] == SUCCESS and float(clutter.displacement[0]) < 0.02
  assert r[1] == NOT_LIFTED and r[2] == NOT_LIFTED
  assert r[3] == PENETRATION_ENV and float(clutter.penetration_env[3]) > MAX_PEN_ENV
  assert float(clutter.penetration_env[0]) <= MAX_PEN_ENV and float(clutter.penetration_object[0]) < 0.005
  assert clutter.summary() == {"success": 1, "penetration_env": 1, "not_lifted": 2}


def test_batch_equals_one_by_one_and_repeats(setup, force):
  fields = ("success", "reason", "contacts", "displacement", "penetration_object")
  for g in range(3):
    one = check_grasps(setup["hand"], setup["single"], setup["T"][g:g + 1], setup["q"][g:g + 1],
                       protocol="force", batch_size=B)
    for f in fields:
      np.testing.assert_allclose(np.asarray(getattr(one, f))[0], np.asarray(getattr(force, f))[g], atol=1e-6)
  again = check_grasps(setup["hand"], setup["single"], setup["T"], setup["q"], protocol="force", batch_size=B)
  for f in fields:
    np.testing.assert_array_equal(np.asarray(getattr(again, f)), np.asarray(getattr(force, f)))


def test_a_program_compiled_ahead_gives_the_same_reports(setup, force):
  from trojax.sim import compile_check
  from trojax.sim.check import _RUNNERS

  compile_check(setup["hand"], setup["single"], B, protocol="force")
  runner = next(r[3] for r in reversed(_RUNNERS.values()) if r[2] is setup["single"])
  assert B in runner.compiled  # what check_grasps now runs for batches of B
  with compile_events() as events:
    ahead = check_grasps(setup["hand"], setup["single"], setup["T"], setup["q"], protocol="force", batch_size=B)
  assert compile_seconds(events) < 0.5, events  # nothing of the check's size traced or compiled
  for name in ("success", "displacement", "penetration_object", "contacts", "reason"):
    np.testing.assert_array_equal(np.asarray(getattr(ahead, name)), np.asarray(getattr(force, name)))
  with pytest.raises(trojax.TrojaxError, match="from points only"):
    compile_check(setup["hand"], Scene.from_points(np.zeros((512, 3)), np.zeros((0, 3))), B)


def test_c_mujoco_reference_agrees(setup, force, clutter):
  hand, desc, signs = setup["hand"], setup["desc"], closing_signs(setup["hand"])
  for protocol, scene, report in (("force", setup["single"], force), ("clutter", setup["table"], clutter)):
    sim = build_sim(hand, desc, scene, protocol)
    for g in (0, 1):
      ref = reference_check(sim, signs, setup["T"][g], setup["q"][g])
      assert ref["reason"] == int(report.reason[g]), (protocol, g, ref)
      assert ref["penetration_object"] == pytest.approx(float(report.penetration_object[g]), abs=1e-3)
    # The batched host entry point: the same reports, as a GraspReport.
    batch = reference_check_grasps(hand, scene, setup["T"][:2], setup["q"][:2], protocol=protocol)
    np.testing.assert_array_equal(batch.reason, np.asarray(report.reason)[:2])
    np.testing.assert_array_equal(batch.success, np.asarray(report.success)[:2])
    np.testing.assert_allclose(batch.penetration_object, np.asarray(report.penetration_object)[:2], atol=1e-3)


def test_travel_by_pull_is_the_running_largest_travel(setup):
  """The force check's travel after each pull (what SimOptions.early_exit reads on MuJoCo Warp)
  rises, ends at the report's displacement, and passes MAX_DISPLACEMENT exactly for the grasps
  that fail."""
  hand, scene = setup["hand"], setup["single"]
  travel = reference_travel_by_pull(hand, scene, setup["T"], setup["q"])
  rep = reference_check_grasps(hand, scene, setup["T"], setup["q"], protocol="force")
  assert travel.shape == (B, 6)
  assert (np.diff(travel, axis=1) >= 0).all()
  np.testing.assert_array_equal(travel[:, -1], rep.displacement)
  np.testing.assert_array_equal((travel > MAX_DISPLACEMENT).any(1), ~rep.success)
  # The open hand lets go in the first pull: early exit skips five of its six.
  assert travel[1, 0] > MAX_DISPLACEMENT and not rep.success[1]


def test_step_timers_count_the_protocol_steps(setup):
  """reference_step_timers: the same report as the plain check, mj_step timed once per protocol
  step of every grasp (1400 for force, 400 for clutter), stages inside the step, and the timer
  callback put back after."""
  hand = setup["hand"]
  for protocol, scene, steps in (("force", setup["single"], 1400), ("clutter", setup["table"], 400)):
    plain = reference_check_grasps(hand, scene, setup["T"], setup["q"], protocol=protocol)
    report, t = reference_step_timers(hand, scene, setup["T"], setup["q"], protocol=protocol)
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(report), strict=True):
      np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    step_s, n = t["STEP"]
    assert n == steps * B and step_s > 0
    assert t["POS_COLLISION"][1] == n and 0 < t["POS_COLLISION"][0] < step_s
    assert t["COL_BROAD"][0] + t["COL_NARROW"][0] <= t["POS_COLLISION"][0] * 1.001
    assert 0 < t["CONSTRAINT"][0] < step_s
  assert mujoco.get_mjcb_time() is None


def test_c_mujoco_reference_over_processes_is_the_same(setup):
  """workers=2 (spawned processes, chunks of the batch) returns exactly the one-process report,
  in grasp order, for both protocols."""
  hand = setup["hand"]
  for protocol, scene in (("force", setup["single"]), ("clutter", setup["table"])):
    one = reference_check_grasps(hand, scene, setup["T"], setup["q"], protocol=protocol)
    two = reference_check_grasps(hand, scene, setup["T"], setup["q"], protocol=protocol, workers=2)
    for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(two), strict=True):
      np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert len(set(np.asarray(one.reason).tolist())) >= 2  # distinct grasps, so order shows
  for bad in (0, -1, 1.5, True):
    with pytest.raises(trojax.TrojaxError, match="workers"):
      reference_check_grasps(hand, setup["single"], setup["T"], setup["q"], workers=bad)


def test_c_mujoco_reference_over_several_scenes_is_per_scene(setup):
  """reference_check_scenes (one pool for every scene) gives each scene's own report: a second scene
  with the box 15 mm off changes the verdicts, and chunks of one grasp each keep scene and order."""
  hand = setup["hand"]
  mesh, T_obj, _ = procedural_box_grasp(hand, setup["desc"])
  T_off = T_obj.copy()
  T_off[:3, 3] += 0.015 * T_off[:3, 0]
  jobs = [(setup["single"], setup["T"], setup["q"]), (Scene.single(mesh, T_off), setup["T"][:3], setup["q"][:3])]
  apart = [reference_check_grasps(hand, sc, T, q) for sc, T, q in jobs]
  assert not np.array_equal(apart[0].displacement[:3], apart[1].displacement)  # the scenes differ
  for workers in (1, 2):
    together = reference_check_scenes(hand, jobs, workers=workers)
    assert len(together) == 2
    for a, b in zip(apart, together, strict=True):
      for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_mjcf_frames_match_forward_kinematics():
  """MuJoCo's body poses from the generated MJCF equal trojax's FK (anchors, slides, mimic)."""
  from pathlib import Path

  data = Path(__file__).parent / "data"
  for name in (HAND, str(data / "anchored.xml"), str(data / "mimic_prismatic.urdf")):
    hand, desc = trojax.load_hand(name), load_description(name)[0]
    sim = build_sim(hand, desc, Scene.single(box([0.02, 0.02, 0.02]), _far()), "force")
    m, d = sim.model, mujoco.MjData(sim.model)
    rng = np.random.default_rng(0)
    q = rng.uniform(hand.lower, hand.upper)
    T_root = _far()
    T_root[:3, 3] = [0.1, -0.2, 0.3]
    m.body_pos[sim.root_body] = T_root[:3, 3]
    values = np.asarray(trojax.hand.model.joint_values(hand, q))
    d.qpos[sim.hand_qpos] = values[sim.hand_links]
    mujoco.mj_kinematics(m, d)
    T = np.asarray(trojax.forward_kinematics(hand, T_root, q))
    for i in sim.hand_links:
      b = m.body(f"link{i}").id
      np.testing.assert_allclose(d.xpos[b], T[i, :3, 3], atol=1e-9)
      np.testing.assert_allclose(d.xmat[b].reshape(3, 3), T[i, :3, :3], atol=1e-9)


def _far():
  T = np.eye(4)
  T[:3, 3] = [1.0, 1.0, 1.0]
  return T


def test_mjcf_pairs_equalities_and_actuators(setup):
  hand, desc = setup["hand"], setup["desc"]
  xml = mjcf(hand, desc, setup["table"], "clutter")
  assert '<joint joint1="f2_j2" joint2="f2_j1"' in xml  # the mimic joint
  sim = build_sim(hand, desc, setup["table"], "clutter")
  m = sim.model
  assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)  # only explicit pairs
  n_hand, n_env = len(sim.hand_geoms), len(sim.env_geoms)
  assert m.npair == n_hand * len(sim.object_geoms) + (n_hand + 1 + len(sim.object_geoms)) * n_env
  assert m.nu == hand.num_joints + 3 and len(sim.arm_geoms) == 1
  assert m.opt.gravity[2] < 0 and build_sim(hand, desc, setup["single"], "force").model.opt.gravity[2] == 0


def test_fitted_primitive_encloses_the_mesh():
  from trojax.hand.description import Geometry
  from trojax.hand.features import geometry_mesh

  for seed in range(4):
    m = random_hull(seed=seed, extent=0.05)
    g = Geometry("mesh", np.eye(4), vertices=np.asarray(m.vertices), faces=np.asarray(m.faces))
    fit = geometry_mesh(fit_primitive(g))
    assert fit.volume >= m.volume * 0.95
    # every mesh vertex inside the fitted shape's (convex) surface, within tessellation error
    assert np.all(fit.convex_hull.nearest.signed_distance(np.asarray(m.vertices)) > -1.5e-3)


def _obstacles(n: int, seed: int = 0):
  rng = np.random.default_rng(seed)
  out = []
  for i in range(n):
    T = np.eye(4)
    T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    if np.linalg.det(T[:3, :3]) < 0:
      T[:3, 0] *= -1
    T[:3, 3] = [0.3 + 0.1 * (i % 4), 0.3 + 0.15 * (i // 4), 0.05]
    out.append((random_hull(seed=10 + i, extent=0.06), T))
  return out


def test_evaluator_options_give_the_protocol_outcomes(setup):
  from trojax.train.evaluate import _eval_sim

  hand, table = setup["hand"], setup["table"]
  scene = Scene.make(table.target, table.T_world_object, env="table", obstacles=_obstacles(8))
  # More hand x obstacle pairs than max_geom_pairs keeps, so the limit is exercised.
  sim = build_sim(hand, setup["desc"], scene, "clutter")
  assert len(sim.hand_geoms) * 8 > 1.5 * _eval_sim().max_geom_pairs
  # The protocol's outcome from C MuJoCo with every pair and the obstacles' hulls (an MJX run of
  # that took about 5 of this test's 6 minutes on 2 cores, for the same outcomes).
  exact = reference_check_grasps(hand, scene, setup["T"], setup["q"], protocol="clutter")
  fast = check_grasps(hand, scene, setup["T"], setup["q"], protocol="clutter", batch_size=B,
                      options=_eval_sim())
  np.testing.assert_array_equal(np.asarray(fast.success), np.asarray(exact.success))
  np.testing.assert_array_equal(np.asarray(fast.reason), np.asarray(exact.reason))
  assert np.asarray(exact.success).any()


def test_box_obstacles_enclose_their_hulls(setup):
  from trojax.sim.build import SimOptions

  hand, desc, table = setup["hand"], setup["desc"], setup["table"]
  obs = _obstacles(3)
  scene = Scene.make(table.target, table.T_world_object, env="table", obstacles=obs)
  exact = build_sim(hand, desc, scene, "clutter").model
  boxed = build_sim(hand, desc, scene, "clutter", SimOptions(obstacle_geometry="box")).model
  obstacle_geoms = lambda m: [g for g in range(m.ngeom) if m.geom(g).name.startswith("env_obs")]
  assert {int(exact.geom_type[g]) for g in obstacle_geoms(exact)} == {int(mujoco.mjtGeom.mjGEOM_MESH)}
  assert {int(boxed.geom_type[g]) for g in obstacle_geoms(boxed)} == {int(mujoco.mjtGeom.mjGEOM_BOX)}
  assert boxed.nmesh == exact.nmesh - len(obs) and boxed.npair == exact.npair
  d = mujoco.MjData(boxed)
  mujoco.mj_forward(boxed, d)
  for i, g in enumerate(obstacle_geoms(boxed)):  # every hull vertex inside its world box
    mesh, T = obs[i]
    v = np.asarray(mesh.vertices) @ T[:3, :3].T + T[:3, 3]
    local = (v - d.geom_xpos[g]) @ d.geom_xmat[g].reshape(3, 3)
    assert np.all(np.abs(local) <= boxed.geom_size[g] + 1e-6)
  with pytest.raises(trojax.TrojaxError, match="obstacle_geometry"):
    SimOptions(obstacle_geometry="hull")


@pytest.mark.parametrize("seed", range(8))
def test_procedural_closing_signs(seed):
  hand = trojax.load_hand(f"procedural:{seed}")
  signs = dict(zip(hand.joint_names, closing_signs(hand)))
  for name, s in signs.items():
    if "_j" in name:
      assert s == 1, name  # flexion closes positively
    else:
      assert s == 0, name  # abduction moves sideways, opposition twists the straight thumb


# Closing signs recorded per hand in docs/HANDS.md ("Closing:").
_LIBRARY_SIGNS = {
    "barrett": {"finger_1_med_joint": -1, "finger_2_med_joint": -1, "finger_3_med_joint": -1,
                "finger_1_dist_joint": -1, "finger_3_dist_joint": -1, "finger_1_prox_joint": 0},
    "dclaw": {"joint_f1_1": -1, "joint_f1_2": 1, "joint_f2_1": 1, "joint_f2_2": -1, "joint_f3_1": 1,
              "joint_f3_2": 1, "joint_f1_0": 0},
    "allegro": {"joint_1.0": 1, "joint_2.0": 1, "joint_3.0": 1, "joint_12.0": 1, "joint_0.0": 0, "joint_4.0": 0,
                "joint_13.0": 0, "joint_14.0": 1},
}


@pytest.mark.parametrize("name", sorted(_LIBRARY_SIGNS))
def test_library_closing_signs(name):
  hand = trojax.load_hand(name)
  signs = dict(zip(hand.joint_names, closing_signs(hand)))
  for joint, s in _LIBRARY_SIGNS[name].items():
    assert signs[joint] == s, joint


def test_protocol_targets():
  hand = trojax.load_hand(HAND)
  signs = closing_signs(hand)
  q = 0.5 * (hand.lower + hand.upper)
  start, target = protocol_targets(hand, q, signs)
  up, down, still = signs > 0, signs < 0, signs == 0
  np.testing.assert_allclose(start[up], q[up] + 0.25 * (hand.lower - q)[up])
  np.testing.assert_allclose(target[up], q[up] + 0.15 * (hand.upper - q)[up])
  np.testing.assert_allclose(start[down], q[down] + 0.25 * (hand.upper - q)[down])
  np.testing.assert_allclose(start[still], q[still])
  np.testing.assert_allclose(target[still], q[still])


def test_bad_inputs_raise(setup):
  hand, T, q, single = setup["hand"], setup["T"], setup["q"], setup["single"]
  bad_q = q.copy()
  bad_q[0, 3] = hand.upper[3] + 0.1
  with pytest.raises(trojax.TrojaxError, match="outside its limits"):
    check_grasps(hand, single, T, bad_q)
  with pytest.raises(trojax.TrojaxError, match="T_world_root"):
    check_grasps(hand, single, T[:, :3], q)
  with pytest.raises(trojax.TrojaxError, match="q: expected shape"):
    check_grasps(hand, single, T, q[:, :-1])
  with pytest.raises(trojax.TrojaxError, match="q: expected shape"):
    check_grasps(hand, single, T, q[:2])
  skew = T.copy()
  skew[0, :3, :3] *= 2
  with pytest.raises(trojax.TrojaxError, match="rigid"):
    check_grasps(hand, single, skew, q)
  with pytest.raises(trojax.TrojaxError, match="points only"):
    check_grasps(hand, Scene.from_points(single.object_points), T, q)
  with pytest.raises(trojax.TrojaxError, match="needs an environment"):
    check_grasps(hand, single, T, q, protocol="clutter")
  with pytest.raises(trojax.TrojaxError, match="protocol"):
    check_grasps(hand, single, T, q, protocol="lift")
  with pytest.raises(trojax.TrojaxError, match="signs"):
    check_grasps(hand, single, T, q, signs=np.full(hand.num_joints, 2))
  with pytest.raises(trojax.TrojaxError, match="NaN"):
    check_grasps(hand, single, T, np.where(np.eye(4, hand.num_joints) > 0, np.nan, q))


def test_diversity_metrics():
  rng = np.random.default_rng(0)
  T = np.tile(np.eye(4), (50, 1, 1))
  T[:, :3, 3] = rng.normal(size=(50, 3))
  q = rng.normal(size=(50, 10))
  x_std = np.mean(np.concatenate([T[:, :3, 3].std(0), np.zeros(3), q.std(0)]))
  assert diversity_std(T, q) == pytest.approx(x_std)
  ok = np.arange(50) < 10
  assert diversity_std(T, q, ok) == pytest.approx(np.mean(np.concatenate(
      [T[ok, :3, 3].std(0), np.zeros(3), q[ok].std(0)])))
  assert 0 < diversity_pca(T, q) < 1
  line = np.outer(np.linspace(0, 1, 20), np.ones(10))
  assert diversity_pca(np.tile(np.eye(4), (20, 1, 1)), line) == pytest.approx(1.0)
  assert np.isnan(diversity_std(T[:1], q[:1]))


def _mimic_lag(name: str, mimic_damping: bool) -> float:
  """Largest |q_mimic - (offset + multiplier x q_source)| (rad) over the force protocol's first
  0.25 s of closing, the hand alone (object 1 m away), in C MuJoCo from the generated MJCF."""
  from trojax.hand.model import joint_values
  from trojax.sim.build import SimOptions

  hand, desc = trojax.load_hand(name), load_description(name)[0]
  far = np.eye(4)
  far[:3, 3] = [1.0, 0.0, 0.0]
  sim = build_sim(hand, desc, Scene.single(box((0.04, 0.04, 0.04)), far), "force",
                  SimOptions(mimic_damping=mimic_damping))
  m, d = sim.model, mujoco.MjData(sim.model)
  q = (np.asarray(hand.lower) + np.asarray(hand.upper)) / 2
  start, target = protocol_targets(hand, q, closing_signs(hand))
  d.qpos[sim.hand_qpos] = np.asarray(joint_values(hand, start))[sim.hand_links]
  d.ctrl[:hand.num_joints] = target
  eqs = [e for e in range(m.neq) if m.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT]
  assert eqs, f"{name} has no mimic joint"
  a1, a2 = (np.array([m.jnt_qposadr[getattr(m, f"eq_obj{k}id")[e]] for e in eqs]) for k in (1, 2))
  c0, c1 = np.array([m.eq_data[e][0] for e in eqs]), np.array([m.eq_data[e][1] for e in eqs])
  lag = 0.0
  for _ in range(int(0.25 / m.opt.timestep)):
    mujoco.mj_step(m, d)
    lag = max(lag, float(np.abs(d.qpos[a1] - (c0 + c1 * d.qpos[a2])).max()))
  return lag


@pytest.mark.parametrize("name", ["procedural:1", "schunk_svh"])
def test_mimic_joints_keep_up_with_their_sources_while_closing(name):
  """With the drive's damping on mimic joints, every mimic joint stays within 0.1 rad of its
  equality while the fingers close (seen: 0.054 on both). Without it the mimic joints run ahead
  of their sources, whose damping MuJoCo applies implicitly after solving the equality (seen:
  0.21 and 0.26 rad): the case that threw free objects out of Schunk SVH's grasps."""
  assert _mimic_lag(name, True) < 0.1 < 0.15 < _mimic_lag(name, False)


# A child with two forced CPU devices (XLA_FLAGS must be set before jax is imported) checks the
# module's grasps split over both and writes the reports; compared here with `force`, one device.
# Batches of 3, 4 and 4+1 grasps all run its one program (2 grasps a device), compiled ahead.
TWO_DEVICES = """
import sys
import jax
import numpy as np
import trojax
from trojax.hand.library import load_description
from trojax.scene import Scene
from trojax.sim import check_grasps, compile_check
from trojax.sim.check import _RUNNERS
from trojax.sim.grasps import procedural_box_grasp
sys.path.insert(0, {tests!r})
from compiles import compile_events, compile_seconds

assert len(jax.devices()) == 2, jax.devices()
hand, desc = trojax.load_hand({hand!r}), load_description({hand!r})[0]
mesh, T_obj, _ = procedural_box_grasp(hand, desc)
single = Scene.single(mesh, T_obj)
grasps = np.load(sys.argv[1])
T, q = grasps["T"], grasps["q"]
check = lambda T, q, **kw: check_grasps(hand, single, T, q, protocol="force", **kw)
compile_check(hand, single, 3, protocol="force", devices=2)  # 3 grasps a call: 4 over 2 devices
with compile_events() as events:
  four = check(T, q, batch_size=4, devices=2)
odd = check(T[:3], q[:3], devices=2)  # default batch: 4 (3 rounded up), padded with grasp 2
five = check(np.concatenate([T, T[:1]]), np.concatenate([q, q[:1]]), batch_size=3,
             devices=jax.devices()[:2])  # 3 rounded up to 4 a call; the same devices as 2
out = dict(programs=len(_RUNNERS), compile_s=compile_seconds(events),
           four_devices=len(four.reason.sharding.device_set),
           shard_rows=[s.data.shape[0] for s in four.reason.addressable_shards])
for name, r in (("four", four), ("odd", odd), ("five", five)):
  for f in ("success", "displacement", "penetration_object", "penetration_env", "contacts", "reason"):
    out[name + "." + f] = np.asarray(getattr(r, f))
np.savez(sys.argv[2], **out)
"""


def test_two_devices_give_the_one_device_reports(setup, tmp_path):
  import subprocess
  import sys
  from pathlib import Path

  from test_train import subprocess_env

  np.savez(tmp_path / "grasps.npz", T=setup["T"], q=setup["q"])
  env = subprocess_env(XLA_FLAGS="--xla_force_host_platform_device_count=2")
  child = TWO_DEVICES.format(hand=HAND, tests=str(Path(__file__).parent))
  res = subprocess.run([sys.executable, "-c", child, str(tmp_path / "grasps.npz"), str(tmp_path / "out.npz")],
                       env=env, capture_output=True, text=True, timeout=600)
  assert res.returncode == 0, res.stderr[-3000:]
  out = np.load(tmp_path / "out.npz")
  assert int(out["programs"]) == 1  # devices=2 and jax.devices()[:2] share one runner
  assert float(out["compile_s"]) < 0.5  # the program compile_check made ahead ran
  assert int(out["four_devices"]) == 2 and list(out["shard_rows"]) == [2, 2]  # split, not gathered
  # Every call below runs 2 grasps a device, so the one-device reference runs batches of 2: XLA's
  # CPU code for a batch of 2 rounds differently from one of 4, and over the 7 s check that moved
  # grasp 0's displacement by 1.6e-6 m (of 1.16e-3) on an AMD EPYC (2026-12-24).
  force = check_grasps(setup["hand"], setup["single"], setup["T"], setup["q"], protocol="force", batch_size=2)
  for name, rows in (("four", [0, 1, 2, 3]), ("odd", [0, 1, 2]), ("five", [0, 1, 2, 3, 0])):
    for f in ("success", "reason", "contacts"):
      np.testing.assert_array_equal(out[f"{name}.{f}"], np.asarray(getattr(force, f))[rows],
                                    err_msg=f"{name}.{f}")
    for f in ("displacement", "penetration_object", "penetration_env"):
      np.testing.assert_allclose(out[f"{name}.{f}"], np.asarray(getattr(force, f))[rows], atol=1e-6,
                                 err_msg=f"{name}.{f}")


@pytest.mark.parametrize("devices, says", [(0, "asked for 0"), (2, "there are 1"), (True, "device count"),
                                           ("cpu", "sequence of jax"), ([], "non-empty"),
                                           (["cpu:0"], "not a jax device"),
                                           (lambda: jax.devices() * 2, "appears twice")])
def test_bad_devices_raise(setup, devices, says):
  from trojax.sim import compile_check

  devices = devices() if callable(devices) else devices
  with pytest.raises(trojax.TrojaxError, match=f"devices: .*{says}"):
    check_grasps(setup["hand"], setup["single"], setup["T"], setup["q"], devices=devices)
  with pytest.raises(trojax.TrojaxError, match=f"devices: .*{says}"):
    compile_check(setup["hand"], setup["single"], B, devices=devices)
