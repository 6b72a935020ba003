"""The MJX evaluation hook on a dataset folder: held-out scenes, sampled grasps, the data's own rate.

The dataset is one held-out tabletop scene whose four rows are the simulator tests' hand-made
grasps of a box (tests/simref.py): closed until contact, fingers open, 20 cm back, 1.5 cm into the
table. The clutter protocol's own outcomes for them are known (tests/test_sim.py: success,
not_lifted, not_lifted, penetration_env), so `data_success_rate` must be 1/4; a row of another
object keeps the training split non-empty.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

import trojax
from trojax.data import objects, schema
from trojax.scene.scene import EnvSpec
from trojax.train import config as config_lib
from trojax.train.evaluate import make

from simref import box_grasp

HAND = "procedural:1"


def _row(g, T_root, q, target_id, scene_id):
  D = np.full(5, 0.5)
  return dict(target_id=target_id, T_world_object=g["T_obj"], scene_type="table",
              scene_dims=EnvSpec("table").dims, obstacles=[], cloud_seed=7, scene_id=scene_id,
              hand=HAND, grasp_type=0, T_world_root=T_root, q=q, D_obj=D[0], D_env_prox=D[1],
              D_env_enc=D[2], D_env=D[3], D_avg=D[4])


def test_mjx_evaluator_reports_the_datas_own_success_rate(tmp_path):
  g = box_grasp(HAND)
  hand = g["hand"]
  away = g["T_root"].copy()
  away[:3, 3] -= 0.2 * (g["T_root"] @ hand.T_root_palm)[:3, 2]
  sunk = g["T_root"].copy()
  sunk[2, 3] -= 0.015
  held = [_row(g, T, q, g["object_id"], 1) for T, q in
          [(g["T_root"], g["q"]), (g["T_root"], hand.rest), (away, g["q"]), (sunk, g["q"])]]
  other = _row(g, g["T_root"], g["q"], objects.TINY[0], 2)
  assert objects.TINY[0] != g["object_id"]
  trojax.data.write_shard(tmp_path / "a.npz", schema.pack_rows(held + [other]))

  base = config_lib.preset("tiny")
  cfg = dataclasses.replace(
      base, data=dataclasses.replace(base.data, dir=str(tmp_path), held_out=(g["object_id"],)),
      eval=dataclasses.replace(base.eval, every=1, kind="mjx", scenes=1, grasps=4, ik_seeds=2))
  evaluator = make(cfg)
  params = trojax.model.init(cfg.model_config(), key=jax.random.key(0))
  evaluator.start_warm(params)  # as the training loop does: compiles in a thread, joined below
  out = evaluator(params, 1)
  assert evaluator.warm_error is None
  from trojax.sim.check import _RUNNERS
  [(scene, hand, _)] = evaluator.items
  assert any(r[2] is scene and 4 in r[3].compiled for r in _RUNNERS.values())
  assert out["data_success_rate"] == 0.25
  assert out["grasps"] == 4 and 0.0 <= out["success_rate"] <= 1.0
  fails = sum(v for k, v in out.items() if k.startswith("fail_"))
  assert fails + round(4 * out["success_rate"]) <= 4  # reasons only for grasps that were checked
  assert np.isnan(out["diversity"]) or out["diversity"] >= 0
  assert 0.0 <= out["unrelaxed_success_rate"] <= 1.0
  assert 0.0 <= out["closed_success_rate"] <= 1.0


def test_mjx_evaluator_relaxes_and_closes_what_it_checks_and_counts_the_raw_grasps(tmp_path):
  """With eval.relax the check runs on relaxed grasps where it would reject the sampled ones at
  once: the box grasp pushed 8 mm into the box fails the clutter protocol at once as given
  (penetration_object), and relaxed it starts clear of the box and is simulated (here the opened
  fingers then miss the lift: not_lifted), while a grasp that passes that gate is left as it is,
  though relax alone would open it; without eval.relax the grasps go through as given. Closed to
  contact again (eval.close) it holds.
  unrelaxed_success_rate and closed_success_rate are C MuJoCo clutter checks of the sampled
  grasps themselves and of the relaxed ones closed, recomputed here from the same samples."""
  from trojax.sim.check import REASONS, reference_check_grasps
  from trojax.sim.closing import closing_signs
  from trojax.sim.relax import MAX_DEPTH, relax_scenes
  from trojax.train.evaluate import _eval_sim

  g = box_grasp(HAND)
  hand = g["hand"]
  rows = [_row(g, g["T_root"], g["q"], g["object_id"], 1), _row(g, g["T_root"], g["q"], objects.TINY[0], 2)]
  trojax.data.write_shard(tmp_path / "a.npz", schema.pack_rows(rows))
  base = config_lib.preset("tiny")
  cfg = dataclasses.replace(
      base, data=dataclasses.replace(base.data, dir=str(tmp_path), held_out=(g["object_id"],)),
      eval=dataclasses.replace(base.eval, kind="mjx", scenes=1, grasps=4, ik_seeds=2,
                               data_reference=False))  # the first test's batch: its compiled check
  evaluator = make(cfg)
  [(scene, hand, _)] = evaluator.items
  sunk = g["T_root"].copy()
  sunk[:3, 3] += 0.008 * (g["T_root"] @ hand.T_root_palm)[:3, 2]  # along the approach axis
  opts = dict(protocol="clutter", options=_eval_sim())
  before = reference_check_grasps(hand, scene, sunk[None], g["q"][None], **opts)
  assert REASONS[int(before.reason[0])] == "penetration_object"
  T, q = evaluator.checked(scene, hand, sunk[None], g["q"][None])
  after = reference_check_grasps(hand, scene, T, q, **opts)
  assert REASONS[int(after.reason[0])] != "penetration_object"
  assert float(after.penetration_object[0]) < 0.5 * float(before.penetration_object[0])
  assert not np.allclose(T, sunk[None])
  # Only what the check rejects at once is relaxed. The row's grasp squeezed ~4 mm into the box
  # holds as given (under the check's 5 mm) though relax alone would open it (over its 3 mm):
  # beside the sunk grasp it goes to the check exactly as given, and the sunk one as relaxed alone.
  squeezed = np.clip(g["q"] + 0.05 * closing_signs(hand), hand.lower, hand.upper)
  rep = reference_check_grasps(hand, scene, g["T_root"][None], squeezed[None], **opts)
  assert REASONS[int(rep.reason[0])] == "success" and MAX_DEPTH < float(rep.penetration_object[0]) < 0.005
  (_, q_alone, _), = relax_scenes(hand, [(scene, g["T_root"][None], squeezed[None])], **opts)
  assert np.abs(q_alone[0] - squeezed).max() > 0.01
  both_T, both_q = np.stack([sunk, g["T_root"]]), np.stack([g["q"], squeezed])
  T2, q2 = evaluator.checked(scene, hand, both_T, both_q)
  np.testing.assert_array_equal(T2[1], g["T_root"])
  np.testing.assert_array_equal(q2[1], squeezed)
  np.testing.assert_allclose(T2[0], T[0], atol=1e-12)
  np.testing.assert_allclose(q2[0], q[0], atol=1e-12)
  # eval.close: each finger closed again from the relaxed q closes it back onto the box, as the
  # row's own q was made (tests/simref.py: close_until_contact from rest), and the grasp holds.
  qc = evaluator.closed(scene, hand, T, q)
  assert np.all(closing_signs(hand) * (qc - q) >= 0) and np.abs(qc - q).max() > 0.3
  np.testing.assert_allclose(qc[0], g["q"], atol=0.02)
  assert REASONS[int(reference_check_grasps(hand, scene, T, qc, **opts).reason[0])] == "success"
  off = make(dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, relax=False)))
  T0, q0 = off.checked(scene, hand, sunk[None], g["q"][None])
  np.testing.assert_array_equal(T0, sunk[None])
  np.testing.assert_array_equal(q0, g["q"][None])

  params = trojax.model.init(cfg.model_config(), key=jax.random.key(0))
  Ts, qs = evaluator.sampled(params, 0)
  raw = reference_check_grasps(hand, scene, Ts, qs, **opts).success.sum() / cfg.eval.grasps
  out = evaluator(params, 1)
  assert out["unrelaxed_success_rate"] == raw
  Tr, qr = evaluator.checked(scene, hand, Ts, qs)
  closed = reference_check_grasps(hand, scene, Tr, evaluator.closed(scene, hand, Tr, qr), **opts)
  assert out["closed_success_rate"] == closed.success.sum() / cfg.eval.grasps


def test_main_jobs_sampler_warm_up_compiles_what_the_evaluation_samples(tmp_path):
  """trojax.train.main_job compiles the evaluation's sampler in the data stage, on a stand-in
  scene (its held-out object on a bare table), before the held-out scene exists: sampling the real
  held-out scene afterwards must trace and compile nothing of the sampler's size."""
  from compiles import compile_events, compile_seconds
  from trojax.train.main_job import _sampler_warm

  g = box_grasp(HAND)
  rows = [_row(g, g["T_root"], g["q"], g["object_id"], 1), _row(g, g["T_root"], g["q"], objects.TINY[0], 2)]
  trojax.data.write_shard(tmp_path / "a.npz", schema.pack_rows(rows))
  base = config_lib.preset("tiny")
  cfg = dataclasses.replace(
      base, data=dataclasses.replace(base.data, dir=str(tmp_path), held_out=(g["object_id"],)),
      eval=dataclasses.replace(base.eval, kind="mjx", scenes=1, grasps=3, ik_seeds=2))
  _sampler_warm(cfg)()
  evaluator = make(cfg)
  [(scene, hand, _)] = evaluator.items
  params = trojax.model.init(cfg.model_config(), key=jax.random.key(1))
  with compile_events() as events:
    grasps = trojax.sample(params, scene, hand, num_grasps=3, num_seeds=2, key=evaluator.key)
    jax.block_until_ready(grasps.q)
  assert compile_seconds(events) < 0.5, events
  assert grasps.q.shape == (3, hand.num_joints)


def test_first_scenes_take_the_hands_in_turn():
  """A dataset lists each hand's rows together; the evaluated scenes must not all be the first
  hand's. Rows: 3 of hand a (scenes 0, 0, 1), then hand b (2, 3), then hand a again with other
  parameters (4)."""
  from types import SimpleNamespace as Row

  from trojax.train.evaluate import first_scenes, hands_in_turn

  rows = [Row(hand="a", hand_params="", scene_id=s) for s in (0, 0, 1)]
  rows += [Row(hand="b", hand_params="", scene_id=s) for s in (2, 3)] + [Row(hand="a", hand_params="x", scene_id=4)]
  assert [r.scene_id for r in first_scenes(rows, 3)] == [0, 2, 4]
  assert [r.scene_id for r in first_scenes(rows, 9)] == [0, 2, 4, 1, 3]
  assert first_scenes(rows, 3)[0] is rows[0]  # a scene's first row
  one_hand = [Row(hand="a", hand_params="", scene_id=s) for s in (5, 5, 6, 7)]
  assert [r.scene_id for r in first_scenes(one_hand, 2)] == [5, 6]  # as before: the first scenes
  assert sorted(map(id, hands_in_turn(rows))) == sorted(map(id, rows))  # a reordering, nothing lost


def test_rates_by_hand():
  from trojax.train.evaluate import rates_by_hand

  assert rates_by_hand(["a", "b", "a"], [4, 0, 2], grasps=8) == {"success_rate_a": 6 / 16, "success_rate_b": 0.0}
  assert rates_by_hand(["a", "a"], [4, 2], grasps=8) == {}  # one hand: success_rate says it all
