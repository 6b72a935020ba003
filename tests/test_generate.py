"""trojax.data.generate's bookkeeping (subsets per kind, a folder resumes only under its config) and
stage 3's final clutter check."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest

import trojax
from trojax.data import generate
from trojax.data.objects import parse
from trojax.scene import Scene

from simref import box_grasp

IDS = ("box:0.05,0.06,0.07", "sphere:0.03", "box:0.08,0.05,0.05", "capsule:0.02,0.05", "sphere:0.04")


def test_subsets_keep_order_size_and_one_kind_each():
  mixed = generate._subsets(IDS, 2, by_kind=False)
  assert mixed == [IDS[0:2], IDS[2:4], IDS[4:]]
  by_kind = generate._subsets(IDS, 1, by_kind=True) + generate._subsets(IDS, 128, by_kind=True)
  for sub in by_kind:
    assert len({parse(i)[0] for i in sub}) == 1
  assert sorted(i for sub in generate._subsets(IDS, 128, by_kind=True) for i in sub) == sorted(IDS)
  assert [len(s) for s in generate._subsets(IDS, 1, by_kind=True)] == [1] * len(IDS)


def test_resume_config_check_names_the_field_and_accepts_new_defaults(tmp_path):
  cfg = generate.PRESETS["tiny"]
  path = tmp_path / "config.json"
  generate._check_config(path, cfg)  # a new folder: nothing to compare
  old = dataclasses.asdict(cfg)
  del old["group_by_kind"]  # written before the field existed: counts as its default
  path.write_text(json.dumps(old))
  generate._check_config(path, cfg)
  with pytest.raises(trojax.TrojaxError, match="iterations: 12 there, 3 here"):
    generate._check_config(path, dataclasses.replace(cfg, iterations=3))
  with pytest.raises(trojax.TrojaxError, match="group_by_kind"):
    generate._check_config(path, dataclasses.replace(cfg, group_by_kind=True))


def test_stage3_keeps_only_rows_that_pass_the_clutter_check():
  """The hand-made box grasps of tests/simref.py on a table: closed until contact, fingers open
  (rest pose), 20 cm back and 1.5 cm into the table. Only the first passes the clutter protocol
  (tests/test_sim.py checks those outcomes in MJX), so only it may become a row."""
  g = box_grasp("procedural:1")
  hand, T = g["hand"], g["T_root"]
  away, sunk = T.copy(), T.copy()
  away[:3, 3] -= 0.2 * (T @ hand.T_root_palm)[:3, 2]
  sunk[2, 3] -= 0.015
  scene = Scene.make(g["mesh"], g["T_obj"], env="table")
  kept = [generate._passes_clutter(hand, scene, T_root, q)
          for T_root, q in [(T, g["q"]), (T, hand.rest), (away, g["q"]), (sunk, g["q"])]]
  assert kept == [True, False, False, False]


def test_stage1_files_from_before_validation_are_refused(tmp_path):
  """A folder whose stage-1 file predates validation (no saved_by_object) would pass the config
  check (the new fields default to on) and silently feed unvalidated grasps to stages 2-3."""
  cfg = dataclasses.replace(generate.PRESETS["tiny"], grasp_types=("power",))
  ids = (IDS[0],)
  path = generate._floating_path(tmp_path, "procedural:1", "power", 0)
  generate._save_npz(path, object_ids=np.array(ids), object_index=np.zeros(0, np.int64),
                     T_object_root=np.zeros((0, 4, 4)), q=np.zeros((0, 9)), steps_to_half=np.array([-1]),
                     budget=np.int64(12), success_rate=np.zeros(1), curve=np.zeros((12, 3)))
  with pytest.raises(trojax.TrojaxError, match="before validation"):
    generate.stage1(cfg, tmp_path, "procedural:1", ids, progress=False)
  unvalidated = generate.stage1(dataclasses.replace(cfg, validate=False), tmp_path, "procedural:1", ids,
                                progress=False)
  assert len(unvalidated["power"]) == 1


def test_workers_split_hands_and_spell_out_the_whole_configuration(tmp_path):
  from trojax.data import workers

  hands = ("allegro", "barrett", "schunk_svh", "shadow", "procedural:1")
  parts = workers.groups(hands, 2)
  assert parts == [("allegro", "schunk_svh", "procedural:1"), ("barrett", "shadow")]
  assert workers.groups(hands, 9) == [(h,) for h in hands]
  with pytest.raises(trojax.TrojaxError, match="--workers 0"):
    workers.groups(hands, 0)
  cfg, a = generate.parse_args(["--preset", "gpu", "--out", "x", "--objects", "gpu[:5]", "--iterations", "3",
                                "--num-envs", "64", "--seed", "7", "--grasp-types", "precision", "--workers", "2",
                                "--check-workers", "3"])
  assert a.workers == 2 and a.check_workers == 3
  for g in parts:
    argv = workers.child_argv(cfg, "gpu", tmp_path, g, budget_s=60.0, check_workers=a.check_workers)
    assert argv[1:3] == ["-m", "trojax.data.generate"]
    child, b = generate.parse_args(argv[3:])
    # The child runs the parent's configuration on its own hands, into its own folder.
    assert child == dataclasses.replace(cfg, hands=g)
    assert b.out == str(tmp_path / workers.folder_name(g)) and b.budget == 60.0 and b.workers == 1
    assert b.check_workers == 3
  with pytest.raises(SystemExit):
    generate.parse_args(["--out", "x", "--check-workers", "0"])
  with pytest.raises(trojax.TrojaxError, match="check_workers"):
    generate.generate(generate.PRESETS["tiny"], tmp_path / "never", check_workers=0)
  assert not (tmp_path / "never").exists()  # refused before anything is written


def test_workers_summaries_merge_counts_and_recompute_yields():
  from trojax.data import workers

  def summary(rows, saved, kept, t1):
    stages = {"floating_saved": saved, "floating": kept, "clutter_built": 4, "clutter": rows}
    return {"annotations": rows, "units_done": 2, "units": 3, "stages": stages, "per_unit": {f"h{rows}/o": {}},
            "time_s": {"stage1_s": t1, "stages23_s": 1.0}}

  resumed = dict(summary(3, 10, 2, 5.0), annotations_this_run=1)  # 2 of its 3 rows were there before
  m = workers.merge([resumed, summary(1, 30, 2, 7.0)], 36.0, ("a", "b"), "gpu")
  assert m["annotations"] == 4 and m["annotations_this_run"] == 2
  assert m["units_done"] == 4 and m["units"] == 6 and m["workers"] == 2
  assert m["stages"]["floating_saved"] == 40 and m["yields"]["floating (hold the force check / saved)"] == 0.1
  assert m["yields"]["clutter check (pass / scenes)"] == 0.5
  assert m["time_s"] == {"stage1_s": 12.0, "stages23_s": 2.0, "wall_s": 36.0}
  assert m["annotations_per_hour"] == 200.0 and set(m["per_unit"]) == {"h3/o", "h1/o"}


def test_workers_are_not_started_for_hand_groups_already_done(tmp_path, monkeypatch):
  """A resumed run starts a worker only where units are left; what the finished groups' last
  call made does not count as this call's."""
  from trojax.data import workers
  from trojax.data.objects import object_set
  from trojax.data.shards import MANIFEST

  cfg = dataclasses.replace(generate.PRESETS["tiny"], hands=("procedural:1", "procedural:2"))
  n = len(object_set(cfg.objects))

  def folder(g, done):
    d = tmp_path / workers.folder_name(g)
    d.mkdir(exist_ok=True)
    (d / MANIFEST).write_text(json.dumps({"units": [{"done": k < done} for k in range(n)]}))
    (d / "summary.json").write_text(json.dumps({
        "annotations": 5, "annotations_this_run": 5, "units_done": done, "units": n,
        "stages": {"clutter": 5}, "per_unit": {}, "time_s": {"stage1_s": 3.0, "stages23_s": 4.0}}))

  def started(argv, **kw):
    raise RuntimeError(f"started {argv[argv.index('--out') + 1]}")

  monkeypatch.setattr(workers.subprocess, "Popen", started)
  a, b = workers.groups(cfg.hands, 2)
  folder(a, n), folder(b, n)
  rc, summary = workers.run(cfg, "tiny", tmp_path, workers=2, progress=False)
  assert rc == 0 and summary["annotations"] == 10 and summary["annotations_this_run"] == 0
  assert summary["time_s"]["stage1_s"] == 0.0 and summary["units_done"] == 2 * n
  folder(b, n - 1)  # one unit left there: that worker, and only it, starts
  with pytest.raises(RuntimeError, match=f"started .*{re.escape(workers.folder_name(b))}$"):
    workers.run(cfg, "tiny", tmp_path, workers=2, progress=False)


def test_workers_refuse_a_folder_started_with_other_hand_groups(tmp_path):
  from trojax.data import workers

  workers._check_groups(tmp_path / workers.GROUPS, [("a", "c"), ("b",)])  # new: nothing to compare
  (tmp_path / workers.GROUPS).write_text(json.dumps([["a", "c"], ["b"]]))
  workers._check_groups(tmp_path / workers.GROUPS, [("a", "c"), ("b",)])
  with pytest.raises(trojax.TrojaxError, match="same --workers count"):
    workers._check_groups(tmp_path / workers.GROUPS, [("a",), ("b",), ("c",)])


def test_object_sets_name_each_object_once():
  """Sizes in ids are rounded, so seeded draws can repeat an id (gpu[:50] did, and every unit name
  then clashed); named sets redraw repeats, keeping the ids before them."""
  from trojax.data.objects import object_set

  for name in ("tiny", "primitives", "gpu", "obstacles", "blobs"):
    ids = object_set(name)
    assert len(ids) == len(set(ids)), name
  gpu = object_set("gpu")
  # Ids before the first repeat are those the set always had (datasets made from gpu[:16] resume).
  assert gpu[:3] == ("box:0.0735,0.0735,0.04", "sphere:0.0328", "capsule:0.0289,0.0197")
  assert gpu[10] == "sphere:0.041" and gpu[42] == "box:0.0597,0.0521,0.0389"
  with pytest.raises(trojax.TrojaxError, match=r"repeated \(sphere:0.03\)"):
    object_set("sphere:0.03;box:0.05,0.05,0.05;sphere:0.03")


def test_settle_programs_compiled_during_stage_1_serve_other_objects_and_scenes():
  """_warm_settles compiles one tabletop drop per primitive kind and one clutter settle per
  environment kind; units then run them: the drop for that object, the clutter settle for other
  obstacle sets, targets and environment dims (box geometry: only the count is structure)."""
  from trojax.data.objects import scene_object
  from trojax.data.tabletop import DROP_OPTIONS, initial_poses
  from trojax.scene.clutter import ClutterOptions
  from trojax.scene.scene import EnvSpec
  from trojax.sim.settle import settler

  from compiles import compile_events, compile_seconds

  cfg = dataclasses.replace(generate.PRESETS["tiny"], resting_poses=3, scene_group=2, num_obstacles=2)
  generate._warm_settles(cfg, ("box:0.05,0.06,0.07",), kinds=("shelf",))  # one kind: CI time
  obj = scene_object("box:0.05,0.06,0.07")
  s = settler([scene_object("sphere:0.03"), scene_object("capsule:0.02,0.05")], EnvSpec("shelf", (0.3, 1.0, 0.4, 0.02)),
              [scene_object("box:0.08,0.05,0.05")], ClutterOptions().settle)
  T = np.tile(np.eye(4), (2, 2, 1, 1))
  T[:, 0, :3, 3], T[:, 1, :3, 3] = (0.0, 0.2, 0.05), (0.0, -0.2, 0.05)
  Ts = np.tile(np.eye(4), (2, 1, 1, 1))
  Ts[:, 0, 2, 3] = 0.03
  with compile_events() as events:
    rest = settler([obj], "table", options=DROP_OPTIONS)(initial_poses(obj, 3, seed=0)[:, None])
    clutter = s(T, Ts)
  assert compile_seconds(events) < 0.5, events
  assert rest.at_rest.all() and clutter.T_world.shape == (2, 2, 4, 4)
