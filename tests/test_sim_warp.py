"""The force check on MJX's warp implementation (trojax.sim.check_warp), on the CPU.

MuJoCo Warp compiles its kernels for the CPU through LLVM (about a minute the first time, cached
in ~/.cache/warp) and runs them one world after another, so a batch of 4 takes about 30 s here;
on a GPU it is the fast path. The JAX path and C MuJoCo are the references: the same grasps must
end for the same reasons, with the same contact queries and nearly the same travel.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import trojax
from trojax.scene import Scene
from trojax.sim import build_sim, check as check_mod, check_grasps, check_warp, reference_check_grasps
from trojax.sim.build import SimOptions
from trojax.sim.check import MAX_DISPLACEMENT, SUCCESS, _mat_to_quat
from trojax.sim.check_warp import CONTACTS_PER_PAIR, object_in_root, survivor_batch, warp_runner
from trojax.sim.grasps import with_controls

from simref import box_grasp

HAND = "procedural:1"
B = 4
WARP = SimOptions(impl="warp")


@pytest.fixture(scope="module")
def setup():
  g = box_grasp(HAND)
  T, Q = with_controls(g["hand"], g["T_root"], g["q"])  # the grasp; fingers open; 20 cm back; 1.5 cm down
  return dict(g, single=Scene.single(g["mesh"], g["T_obj"]), T=T, q=Q)


@pytest.fixture(scope="module")
def warp(setup):
  return check_grasps(setup["hand"], setup["single"], setup["T"], setup["q"], protocol="force",
                      batch_size=B, options=WARP)


def test_warp_agrees_with_jax_and_c_mujoco(setup, warp):
  args = (setup["hand"], setup["single"], setup["T"], setup["q"])
  jax_path = check_grasps(*args, protocol="force", batch_size=B)
  c = reference_check_grasps(*args, protocol="force")
  r = np.asarray(warp.reason)
  assert r[0] == SUCCESS and bool(warp.success[0])  # the hand-built grasp holds; the others do not
  np.testing.assert_array_equal(r, np.asarray(jax_path.reason))
  np.testing.assert_array_equal(r, c.reason)
  # Contact queries: the same JAX collision, of the grasp moved into the root frame.
  np.testing.assert_array_equal(np.asarray(warp.contacts), np.asarray(jax_path.contacts))
  np.testing.assert_allclose(np.asarray(warp.penetration_object), np.asarray(jax_path.penetration_object),
                             atol=2e-5)
  # Travel of the held grasp, in mm: another solver's rounding, well inside the 2 cm budget.
  assert abs(float(warp.displacement[0]) - float(c.displacement[0])) < 5e-4
  assert np.all(np.asarray(warp.displacement)[1:] > 0.2)  # the failures fly off


def test_warp_batch_equals_one_by_one(setup, warp):
  one = check_grasps(setup["hand"], setup["single"], setup["T"][:1], setup["q"][:1], protocol="force",
                     batch_size=B, options=WARP)  # padded with copies of itself: other worlds
  for f in ("success", "reason", "contacts", "displacement", "penetration_object"):
    np.testing.assert_allclose(np.asarray(getattr(one, f))[0], np.asarray(getattr(warp, f))[0], atol=1e-6)


def test_survivor_batch_is_the_smallest_allowed_size():
  """Against a search of the allowed sizes (powers of two, multiples of an eighth of the batch,
  the batch), then rounded up to the device count: what early exit pads the survivors to."""
  assert survivor_batch(4608, 16384) == 6144  # Shadow's survivors of bench_sim's grasps (9 of 32)
  assert survivor_batch(1, 16384) == 1 and survivor_batch(3000, 16384) == 4096
  for batch in (1, 4, 9, 100, 16384):
    eighth = -(-batch // 8)
    sizes = sorted({1 << k for k in range(batch.bit_length() + 1)} |
                   {m * eighth for m in range(1, 9)} | {batch})
    for alive in range(1, batch + 1, max(1, batch // 97)):
      want = next(n for n in sizes if n >= alive)
      assert survivor_batch(alive, batch) == want, (alive, batch)
      assert survivor_batch(alive, batch, devices=(0, 1, 2)) == -(-want // 3) * 3
      assert want - alive < min(alive, eighth)  # the padding bound the docstring states


def test_early_exit_keeps_every_outcome(setup, warp, monkeypatch):
  """Closed and pulled once, failed grasps dropped, then the other five pulls (here the held grasp
  goes on alone, in a smaller batch): the same reasons and contact queries, the held grasp's travel as in one
  uninterrupted program (its state carried over exactly), the failures' travel already past
  the limit when they were dropped. The contact queries here run 3 grasps at a time (a full
  chunk and a remainder of 1), `warp`'s all 4 at once: chunking must not move a grasp's answer."""
  monkeypatch.setattr(check_warp, "QUERY_CHUNK", 3)
  early = check_grasps(setup["hand"], setup["single"], setup["T"], setup["q"], protocol="force",
                       batch_size=B, options=SimOptions(impl="warp", early_exit=True))
  for f in ("success", "reason", "contacts"):
    np.testing.assert_array_equal(np.asarray(getattr(early, f)), np.asarray(getattr(warp, f)))
  for f in ("penetration_object", "penetration_env"):
    np.testing.assert_allclose(np.asarray(getattr(early, f)), np.asarray(getattr(warp, f)), atol=1e-7)
  assert len(set(np.asarray(warp.contacts).tolist())) > 1  # the grasps' answers differ, so order shows
  ok, got, full = np.asarray(warp.success), np.asarray(early.displacement), np.asarray(warp.displacement)
  assert ok.any() and not ok.all()
  np.testing.assert_allclose(got[ok], full[ok], atol=1e-6)
  assert np.all(got[~ok] > MAX_DISPLACEMENT) and np.all(got[~ok] <= full[~ok] + 1e-6)
  runner = next(reversed(check_mod._RUNNERS.values()))[3]  # the one this check used
  assert [n for n, _ in runner.last_calls] == [B, int(ok.sum())]  # then the held grasp alone
  assert all(t > 0 for _, t in runner.last_calls)
  with pytest.raises(trojax.TrojaxError, match="SimOptions.early_exit"):
    SimOptions(early_exit=True)


def test_object_in_root_frame(setup):
  sim = build_sim(setup["hand"], setup["desc"], setup["single"], "force")
  rng = np.random.default_rng(0)
  T = np.tile(np.eye(4), (5, 1, 1))
  T[:, :3, :3] = Rotation.random(5, random_state=1).as_matrix()
  T[:, :3, 3] = rng.normal(size=(5, 3))
  p, quat, R_rw = object_in_root(sim, T[:, :3, 3], _mat_to_quat(T[:, :3, :3]))
  T_ro = np.tile(np.eye(4), (5, 1, 1))
  T_ro[:, :3, :3] = [_quat_mat(x) for x in quat]
  T_ro[:, :3, 3] = p
  np.testing.assert_allclose(T @ T_ro, np.broadcast_to(setup["single"].T_world_object, T.shape), atol=1e-9)
  np.testing.assert_allclose(R_rw, np.swapaxes(T[:, :3, :3], 1, 2), atol=1e-12)


def test_warp_runs_the_force_protocol_only(setup):
  table = Scene.make(setup["mesh"], setup["T_obj"], env="table")
  with pytest.raises(trojax.TrojaxError, match="only protocol='force'"):
    check_grasps(setup["hand"], table, setup["T"], setup["q"], protocol="clutter", batch_size=B, options=WARP)
  with pytest.raises(trojax.TrojaxError, match="SimOptions.impl"):
    SimOptions(impl="cuda")


def test_warp_contacts_sets_the_allocation(setup):
  """SimOptions.warp_contacts replaces the per-pair sizing of MuJoCo Warp's contact pool (for
  every world) and of its constraint rows (4 a contact, for pyramidal cones, plus equalities and
  limits); nothing is stepped."""
  signs = np.ones(setup["hand"].num_joints)
  for cap in (None, 6):
    sim = build_sim(setup["hand"], setup["desc"], setup["single"], "force",
                    SimOptions(impl="warp", warp_contacts=cap))
    per_world = cap or int(sim.model.npair) * CONTACTS_PER_PAIR
    d = warp_runner(sim, signs)._data(3)
    assert d._impl.naconmax == 3 * per_world
    assert d._impl.njmax == 4 * per_world + 6 * int(sim.model.neq) + int(sim.model.njnt)
  assert int(sim.model.npair) * CONTACTS_PER_PAIR != 6  # the two sizings differ
  with pytest.raises(trojax.TrojaxError, match="SimOptions.warp_contacts"):
    SimOptions(warp_contacts=0)


def test_iteration_cap_notices_are_off_and_overflows_still_warn(setup):
  """The protocol's 10/10 iteration caps are deliberate, so MuJoCo Warp's per-step notice of
  reaching them is off; the overflows that drop contacts or rows still print."""
  from mujoco import mjx
  from mujoco.mjx.third_party import mujoco_warp as mjw

  sim = build_sim(setup["hand"], setup["desc"], setup["single"], "force", WARP)
  on = int(warp_runner(sim, np.ones(setup["hand"].num_joints)).mw.opt._impl.warn_overflow)
  assert int(mjx.put_model(sim.model, impl="warp").opt._impl.warn_overflow) == int(mjw.OverflowType.ALL)
  assert not on & (mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
  for kind in (mjw.OverflowType.NEFC, mjw.OverflowType.NARROWPHASE, mjw.OverflowType.BROADPHASE):
    assert on & kind, kind


def test_warp_graph_picks_mjx_graph_mode(setup):
  """SimOptions.warp_graph reaches the MuJoCo Warp model MJX steps; None keeps MJX's choice (JAX
  capture on the CPU)."""
  import warp

  modes = {}
  for graph in (None, "NONE", "WARP_STAGED"):
    sim = build_sim(setup["hand"], setup["desc"], setup["single"], "force",
                    SimOptions(impl="warp", warp_graph=graph))
    modes[graph] = warp_runner(sim, np.ones(setup["hand"].num_joints)).mw.opt._impl.graph_mode
  assert modes == {None: warp.JaxCallableGraphMode.JAX, "NONE": warp.JaxCallableGraphMode.NONE,
                   "WARP_STAGED": warp.JaxCallableGraphMode.WARP_STAGED}
  with pytest.raises(trojax.TrojaxError, match="SimOptions.warp_graph"):
    SimOptions(warp_graph="cuda")


def _quat_mat(q) -> np.ndarray:
  import mujoco

  R = np.zeros(9)
  mujoco.mju_quat2Mat(R, np.asarray(q, np.float64))
  return R.reshape(3, 3)


# A child with two forced CPU devices (XLA_FLAGS must be set before jax is imported) runs the
# early-exit check split over both: its two kinds of program (closed and pulled once; pulled
# once more) each run MuJoCo Warp's FFI steps inside shard_map against a Data sized for one
# device's share. The whole-protocol program splits the same way (checked by hand: the same
# reports as one device) but is left out here to keep the child to one minute.
def test_early_exit_over_two_devices_gives_the_one_device_outcomes(setup, warp, tmp_path):
  import subprocess
  import sys

  from test_train import subprocess_env

  child = f"""
import sys
import jax
import numpy as np
sys.path.insert(0, {str(__import__("pathlib").Path(__file__).parent)!r})
from simref import box_grasp
from trojax.scene import Scene
from trojax.sim import check_grasps
from trojax.sim.build import SimOptions
from trojax.sim.check import _RUNNERS

assert len(jax.devices()) == 2, jax.devices()
g = box_grasp({HAND!r})
grasps = np.load(sys.argv[1])
single = Scene.single(g["mesh"], g["T_obj"])
r = check_grasps(g["hand"], single, grasps["T"], grasps["q"], protocol="force", batch_size={B},
                 options=SimOptions(impl="warp", early_exit=True), devices=2)
runner = next(iter(_RUNNERS.values()))[3]
data = runner.data[{B}]
np.savez(sys.argv[2], sizes=sorted(runner.data), naconmax=int(data._impl.naconmax),
         data_devices=len(data.qpos.sharding.device_set),
         **{{f: np.asarray(getattr(r, f)) for f in ("success", "reason", "contacts", "displacement",
                                                   "penetration_object")}})
"""
  np.savez(tmp_path / "grasps.npz", T=setup["T"], q=setup["q"])
  env = subprocess_env(XLA_FLAGS="--xla_force_host_platform_device_count=2")
  res = subprocess.run([sys.executable, "-c", child, str(tmp_path / "grasps.npz"), str(tmp_path / "out.npz")],
                       env=env, capture_output=True, text=True, timeout=600)
  assert res.returncode == 0, res.stderr[-3000:]
  out = np.load(tmp_path / "out.npz")
  per_world = int(build_sim(setup["hand"], setup["desc"], setup["single"], "force").model.npair) * CONTACTS_PER_PAIR
  # B grasps, then the one held grasp alone: padded to 2, one world a device.
  assert list(out["sizes"]) == [1 * 2, B] and int(out["data_devices"]) == 2
  assert int(out["naconmax"]) == B // 2 * per_world  # Data for one device's share, not the batch
  for f in ("success", "reason", "contacts"):
    np.testing.assert_array_equal(out[f], np.asarray(getattr(warp, f)), err_msg=f)
  np.testing.assert_allclose(out["penetration_object"], np.asarray(warp.penetration_object), atol=1e-7)
  ok = np.asarray(warp.success)
  np.testing.assert_allclose(out["displacement"][ok], np.asarray(warp.displacement)[ok], atol=1e-6)
  assert np.all(out["displacement"][~ok] > MAX_DISPLACEMENT)
