"""The main job's pictures (trojax.train.report): loss curves and the held-out grasps as GLB + PNG."""

from __future__ import annotations

import dataclasses
import json

import matplotlib.image
import numpy as np
import pytest
import trimesh

import trojax
from trojax.data import objects, schema
from trojax.errors import TrojaxError
from trojax.hand.features import link_mesh
from trojax.sim.check import REASONS
from trojax.train import config as config_lib
from trojax.train.evaluate import make
from trojax.train.report import held_out_pictures, loss_curves, train_curve

from simref import box_grasp
from test_evaluate import HAND, _row


def test_loss_curves_plot_the_logs_train_lines(tmp_path):
  lines = [{"kind": "start", "step": 0}, {"kind": "train", "step": 10, "loss": 2.0},
           {"kind": "checkpoint", "step": 10}, {"kind": "train", "step": 20, "loss": 0.5}]
  for run in ("a", "b"):
    (tmp_path / run).mkdir()
    (tmp_path / run / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
  steps, loss = train_curve(tmp_path / "a")
  np.testing.assert_array_equal(steps, [10, 20])
  np.testing.assert_array_equal(loss, [2.0, 0.5])
  img = matplotlib.image.imread(loss_curves({"A": tmp_path / "a", "B": tmp_path / "b"}, tmp_path / "c.png"))
  assert img.ndim == 3 and img.shape[1] > 2 * img.shape[0]  # two panels side by side
  with pytest.raises(TrojaxError, match="missing.*log.jsonl"):
    loss_curves({"A": tmp_path / "a", "M": tmp_path / "missing"}, tmp_path / "d.png")
  assert not (tmp_path / "d.png").exists()


def test_held_out_pictures_place_each_checked_grasp_and_name_its_outcome(tmp_path):
  """Two known grasps of the simulator tests' box (tests/simref.py): closed on it (success) and
  the same 20 cm back (not_lifted). The GLB holds the scene once and every shaped link of each
  grasp under a node named by grasp and outcome, placed where the grasp puts it: the first hand
  touches the box, the second is far from it. The PNG has one panel per grasp."""
  g = box_grasp(HAND)
  hand = g["hand"]
  away = g["T_root"].copy()
  away[:3, 3] -= 0.2 * (g["T_root"] @ hand.T_root_palm)[:3, 2]
  rows = [_row(g, g["T_root"], g["q"], g["object_id"], 1), _row(g, g["T_root"], g["q"], objects.TINY[0], 2)]
  trojax.data.write_shard(tmp_path / "a.npz", schema.pack_rows(rows))
  base = config_lib.preset("tiny")
  cfg = dataclasses.replace(
      base, data=dataclasses.replace(base.data, dir=str(tmp_path), held_out=(g["object_id"],)),
      eval=dataclasses.replace(base.eval, kind="mjx", scenes=1, grasps=2))
  evaluator = make(cfg)
  with pytest.raises(TrojaxError, match="checked nothing"):
    held_out_pictures(evaluator, tmp_path / "pics")
  reason = np.array([REASONS.index("not_lifted"), REASONS.index("success")])
  evaluator.last = [dict(item=0, T_world_root=np.stack([away, g["T_root"]]), q=np.stack([g["q"], g["q"]]),
                         reason=reason)]
  glb, png = held_out_pictures(evaluator, tmp_path / "pics")

  scene = trimesh.load(glb, force="scene")
  nodes = scene.graph.nodes_geometry
  shaped = [n for n in hand.link_names if link_mesh(g["desc"], n) is not None]
  for k, outcome in enumerate(["not_lifted", "success"]):
    assert sorted(n for n in nodes if n.startswith(f"grasp{k:02d}_{outcome}/")) == sorted(
        f"grasp{k:02d}_{outcome}/{n}" for n in shaped)
  assert "object" in nodes and not any("arm_proxy" in n for n in nodes)

  def placed(n):  # a node's mesh in the world
    T, geometry = scene.graph[n]
    m = scene.geometry[geometry].copy()
    m.apply_transform(T)
    return m

  inside = trimesh.proximity.ProximityQuery(placed("object")).signed_distance  # > 0 inside

  def nearest(k, outcome):
    v = np.concatenate([placed(n).vertices for n in nodes if n.startswith(f"grasp{k:02d}_{outcome}/")])
    return inside(v).max()
  assert nearest(1, "success") > -0.002  # the closed hand touches the box (within 2 mm)
  assert nearest(0, "not_lifted") < -0.1  # 20 cm back: every vertex more than 10 cm off it
  img = matplotlib.image.imread(png)
  assert img.ndim == 3 and 1.5 * img.shape[0] < img.shape[1] < 2.5 * img.shape[0]  # two panels, one row


def test_atomic_write_gives_plain_file_permissions_and_leaves_nothing_on_error(tmp_path):
  """trojax.files.atomic_write: the file gets what open() would give (0666 less the umask, not
  tempfile's 0600); a write that raises leaves neither the file nor a temporary one."""
  import os
  import stat

  from trojax.files import atomic_write

  old = os.umask(0o022)
  try:
    path = atomic_write(tmp_path / "sub" / "a.txt", lambda tmp: open(tmp, "w").write("x"))
  finally:
    os.umask(old)
  assert path.read_text() == "x" and stat.S_IMODE(path.stat().st_mode) == 0o644

  def fail(tmp):
    open(tmp, "w").write("half")
    raise RuntimeError("disk full")
  with pytest.raises(RuntimeError):
    atomic_write(tmp_path / "b.txt", fail)
  assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]
