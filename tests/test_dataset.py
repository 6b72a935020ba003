"""trojax.data: schema v1 shards, validation, the resumable runner, the loader and its batch source.

Shards are built from synthetic rows (procedural hands, trojax.data.objects.TINY primitives,
random valid poses); nothing is simulated. References are independent: numpy comparisons of what
was written, trojax.forward_kinematics in float64, analytic box surfaces, a real SIGKILL.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

import trojax
from trojax.data import dataset as dataset_lib, objects, schema, shards
from trojax.data.source import DatasetSource
from trojax.errors import TrojaxError
from trojax.train import config as config_lib, data as train_data

ROOT = Path(__file__).resolve().parents[1]
HAND, HAND_B = "procedural:3", "procedural:5"


def random_rotation(rng):
  q = rng.normal(size=4)
  w, x, y, z = q / np.linalg.norm(q)
  return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                   [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                   [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def pose(rng, reach=0.2, z=(0.0, 0.2)):
  T = np.eye(4)
  T[:3, :3] = random_rotation(rng)
  T[:3, 3] = [*rng.uniform(-reach, reach, 2), rng.uniform(*z)]
  return T


def rows(seed: int, n: int, hand: str = HAND, per_scene: int = 3) -> list[dict]:
  """n valid rows; every `per_scene` consecutive rows share one scene (recipe and scene_id)."""
  rng = np.random.default_rng(seed)
  model = trojax.load_hand(hand)
  lo, hi = np.clip(model.lower, -np.pi, np.pi), np.clip(model.upper, -np.pi, np.pi)
  out, scene = [], None
  for i in range(n):
    if i % per_scene == 0:
      kind = ("table", "shelf", "box")[int(rng.integers(3))]
      dims = {"table": (0.6, 0.5), "shelf": (0.3, 0.4, 0.25, 0.015), "box": (0.3, 0.3, 0.12, 0.01)}[kind]
      k = int(rng.integers(0, 4))
      scene = dict(target_id=objects.TINY[int(rng.integers(6))], T_world_object=pose(rng),
                   scene_type=kind, scene_dims=dims,
                   obstacles=[(objects.TINY[int(rng.integers(6))], pose(rng)) for _ in range(k)],
                   cloud_seed=int(rng.integers(2**40)), scene_id=seed * 1000 + i // per_scene)
    D = rng.uniform(size=5)
    out.append(dict(scene, hand=hand, grasp_type=int(rng.integers(2)), T_world_root=pose(rng),
                    q=rng.uniform(lo, hi), D_obj=D[0], D_env_prox=D[1], D_env_enc=D[2], D_env=D[3],
                    D_avg=D.mean()))
  return out


def columns(seed: int, n: int, hand: str = HAND, per_scene: int = 3) -> dict[str, np.ndarray]:
  return schema.pack_rows(rows(seed, n, hand, per_scene))


def assert_columns_equal(a: dict, b: dict) -> None:
  assert set(a) == set(b) == set(schema.NAMES)
  for n in schema.NAMES:
    if a[n].dtype.kind == "U":
      assert b[n].dtype.kind == "U" and a[n].tolist() == b[n].tolist(), n
    else:
      assert a[n].dtype == b[n].dtype and a[n].shape == b[n].shape, n
      assert a[n].tobytes() == b[n].tobytes(), n  # bit for bit, NaN-safe


def write_raw(path: Path, cols: dict, **header) -> None:
  """A shard written around the validator (a buggy or foreign writer): correct per-field
  SHA-256s of whatever `cols` holds, so only the value checks can catch it."""
  per = {n: shards.field_digest(n, a) for n, a in cols.items()}
  head = {"format": shards.SHARD_FORMAT, "schema_version": schema.SCHEMA_VERSION,
          "hand": str(cols["hand"][0]), "hand_params": "", "num_joints": int(cols["q"].shape[1]),
          "rows": len(cols["hand"]), "fields": list(cols), "sha256": per,
          "digest": shards.digest(cols)[1] if set(cols) == set(schema.NAMES) else "",
          "created": {}, "info": {}, **header}
  blob = np.frombuffer(json.dumps(head).encode(), np.uint8)
  np.savez(path, header=blob, **cols)


# Round trip ----------------------------------------------------------------------------------

def test_round_trip_and_dataset_items(tmp_path):
  cols = columns(0, 7)
  head = trojax.data.write_shard(tmp_path / "a.npz", cols, {"stage": "test"})
  back, head2 = trojax.data.read_shard(tmp_path / "a.npz")
  assert_columns_equal(cols, back)
  assert head2 == head and head["info"] == {"stage": "test"}
  assert (head["schema_version"], head["hand"], head["rows"]) == (1, HAND, 7)
  assert head["num_joints"] == trojax.load_hand(HAND).num_joints
  assert not list(tmp_path.glob(".*"))  # no temporary left beside it

  ds = trojax.data.load(tmp_path / "a.npz")
  assert isinstance(ds, trojax.data.Dataset) and len(ds) == 7
  assert_columns_equal(cols, ds.columns)
  for i in (0, 3, -1):
    a, r = ds[i], i % 7
    assert isinstance(a, trojax.data.Annotation) and (a.shard, a.row) == (str(tmp_path / "a.npz"), r)
    np.testing.assert_array_equal(a.T_world_root, cols["T_world_root"][r])
    assert a.q.dtype == np.float32 and a.q.tobytes() == cols["q"][r].tobytes()
    assert a.D_avg == cols["D_avg"][r] and a.target_id == cols["target_id"][r]
    n = int(cols["num_obstacles"][r])
    assert [o for o, _ in a.obstacles] == cols["obstacle_ids"][r, :n].tolist()
  sub = ds[2:5]
  assert isinstance(sub, trojax.data.Dataset) and len(sub) == 3 and sub[0].row == 2
  assert [x.row for x in ds.select([6, 1])] == [6, 1] and len(list(ds)) == 7
  with pytest.raises(IndexError):
    ds[7]


def test_pack_rows_pads_obstacles_and_dims():
  c = columns(1, 6)
  n = c["num_obstacles"]
  for r in range(6):
    assert (c["obstacle_ids"][r, n[r]:] == "").all() and (c["obstacle_ids"][r, :n[r]] != "").all()
    np.testing.assert_array_equal(c["T_world_obstacles"][r, n[r]:], np.tile(np.eye(4), (25 - n[r], 1, 1)))
  table = c["scene_type"] == "table"
  assert (c["scene_dims"][table, 2:] == 0).all()
  for f in schema.FIELDS:  # the field table is what pack_rows produces
    assert (c[f.name].dtype.kind == "U") if f.dtype == "str" else c[f.name].dtype == np.dtype(f.dtype)


# Corruption and validation -------------------------------------------------------------------

def member_data_offset(path: Path, name: str) -> tuple[int, int]:
  """(offset, size) of a zip member's stored bytes."""
  with zipfile.ZipFile(path) as z:
    info = z.getinfo(name)
  raw = path.read_bytes()
  n, m = int.from_bytes(raw[info.header_offset + 26:info.header_offset + 28], "little"), \
      int.from_bytes(raw[info.header_offset + 28:info.header_offset + 30], "little")
  return info.header_offset + 30 + n + m, info.compress_size


def test_truncated_shard_names_the_file(tmp_path):
  p = tmp_path / "t.npz"
  trojax.data.write_shard(p, columns(2, 5))
  p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
  with pytest.raises(TrojaxError, match=r"t\.npz.*truncated"):
    trojax.data.load(p)


def test_flipped_byte_fails_the_checksum_of_its_field(tmp_path):
  p = tmp_path / "f.npz"
  trojax.data.write_shard(p, columns(2, 5))
  off, size = member_data_offset(p, "q.npy")
  raw = bytearray(p.read_bytes())
  raw[off + size // 2] ^= 0x40
  p.write_bytes(bytes(raw))
  with pytest.raises(TrojaxError, match=r"f\.npz: field 'q': .*checksum"):
    trojax.data.load(p)


def test_changed_array_fails_the_sha256(tmp_path):
  """A well-formed zip whose array no longer matches the header's SHA-256 (zip CRCs are fine)."""
  p = tmp_path / "s.npz"
  cols = columns(2, 5)
  trojax.data.write_shard(p, cols)
  with np.load(p) as z:
    head = json.loads(bytes(z["header"]).decode())
  changed = dict(cols, D_obj=cols["D_obj"] * np.float32(0.5))
  np.savez(p, header=np.frombuffer(json.dumps(head).encode(), np.uint8), **changed)
  with pytest.raises(TrojaxError, match=r"s\.npz: field 'D_obj': SHA-256 checksum mismatch"):
    trojax.data.load(p)


def _non_rigid(c):
  c["T_world_root"][3, :3, :3] *= 1.01


def _q_out(c):
  c["q"][4, 2] = trojax.load_hand(HAND).upper[2] + 0.01


def _d_out(c):
  c["D_avg"][2] = 1.5


def _q_width(c):
  c["q"] = c["q"][:, :-1].copy()


def _missing(c):
  del c["D_env"]


@pytest.mark.parametrize("corrupt, field, row", [
    (_non_rigid, "T_world_root", 3), (_q_out, "q", 4), (_d_out, "D_avg", 2), (_q_width, "q", 0),
    (_missing, "D_env", None)])
def test_bad_values_name_file_field_and_row(tmp_path, corrupt, field, row):
  cols = columns(3, 6)
  corrupt(cols)
  p = tmp_path / "bad.npz"
  write_raw(p, cols)
  at = "" if row is None else f", row {row}"
  with pytest.raises(TrojaxError, match=rf"bad\.npz: field '{field}'{at}:"):
    trojax.data.load(p)
  # The writer refuses the same columns and leaves nothing behind.
  with pytest.raises(TrojaxError, match=rf"w\.npz: field '{field}'{at}:"):
    trojax.data.write_shard(tmp_path / "w.npz", cols)
  assert sorted(x.name for x in tmp_path.iterdir()) == ["bad.npz"]


def test_unknown_schema_version(tmp_path):
  p = tmp_path / "v.npz"
  write_raw(p, columns(3, 4), schema_version=2)
  with pytest.raises(TrojaxError, match=r"v\.npz: header field 'schema_version' is 2"):
    trojax.data.load(p)


def _set(field, row, value):
  def f(c):
    c[field][row] = value
  return f


def _pad_id(c):
  n = int(c["num_obstacles"][1])
  c["obstacle_ids"] = c["obstacle_ids"].astype("<U32")
  c["obstacle_ids"][1, n] = objects.TINY[0]


def _other_hand(c):
  c["hand"] = c["hand"].astype("<U16")
  c["hand"][5] = HAND_B


@pytest.mark.parametrize("corrupt, field, row", [
    (_set("grasp_type", 2, 2), "grasp_type", 2), (_set("scene_type", 1, "none"), "scene_type", 1),
    (_set("target_id", 4, "box:0.1"), "target_id", 4), (_pad_id, "obstacle_ids", 1),
    (_set("T_world_object", 3, np.nan), "T_world_object", 3), (_set("cloud_seed", 0, -1), "cloud_seed", 0),
    (_set("scene_dims", 2, [0.3, 0.4, 0.0, 0.01]), "scene_dims", 2), (_other_hand, "hand", 5),
    (_set("num_obstacles", 0, 26), "num_obstacles", 0)])
def test_validate_rules(corrupt, field, row):
  cols = columns(4, 6)
  cols["scene_type"] = cols["scene_type"].astype("<U8")
  cols["scene_type"][2] = "shelf"
  cols["scene_dims"][2] = [0.3, 0.4, 0.25, 0.01]
  schema.validate(cols, where="ok.npz")  # the fixture itself is valid
  corrupt(cols)
  with pytest.raises(TrojaxError, match=rf"X\.npz: field '{field}', row {row}:"):
    schema.validate(cols, where="X.npz")


def test_derived_hand_limits(tmp_path):
  params = json.dumps({"s_link": 0.9, "s_joint": 0.7, "seed": 1, "range_mode": "shrink"})
  derived = schema.hand_model(HAND, params)
  base = trojax.load_hand(HAND)
  assert derived.num_joints == base.num_joints and not np.allclose(derived.upper, base.upper)
  cols = columns(5, 4)
  cols["hand_params"] = np.array([params] * 4)
  cols["q"] = np.tile(((derived.lower + derived.upper) / 2).astype(np.float32), (4, 1))
  trojax.data.write_shard(tmp_path / "d.npz", cols)
  ds = trojax.data.load(tmp_path / "d.npz")
  assert ds.hands == ((HAND, params),) and ds[0].hand_model() is derived
  j = int(np.argmax(base.upper - derived.upper))  # a joint the derived hand shrank at the top
  assert base.upper[j] - derived.upper[j] > 4 * schema.Q_TOLERANCE
  cols["q"][1, j] = (derived.upper[j] + base.upper[j]) / 2  # legal for the base hand only
  with pytest.raises(TrojaxError, match=r"field 'q', row 1: .*outside its limits"):
    trojax.data.write_shard(tmp_path / "e.npz", cols)


# The resumable runner ------------------------------------------------------------------------

def unit_list(fail_at=None, calls=None):
  def make(k):
    def fn():
      if calls is not None:
        calls.append(k)
      if k == fail_at:
        raise RuntimeError(f"unit {k} dies")
      if k == 4:
        return None  # an empty unit
      return columns(10 + k, 3 + k % 3, HAND_B if k % 2 else HAND)
    return fn
  return [(f"scene/{k}", make(k)) for k in range(6)]


def dataset_arrays(folder: Path) -> dict:
  m = json.loads((folder / shards.MANIFEST).read_text())
  return {u["shard"]: trojax.data.read_shard(folder / u["shard"])[0] for u in m["units"] if u["shard"]}


def assert_same_dataset(a: Path, b: Path) -> None:
  assert (a / shards.MANIFEST).read_text() == (b / shards.MANIFEST).read_text()
  assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
  A, B = dataset_arrays(a), dataset_arrays(b)
  assert A.keys() == B.keys() and len(A) == 5
  for k in A:
    assert_columns_equal(A[k], B[k])
  assert_columns_equal(trojax.data.load(a).columns, trojax.data.load(b).columns)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
  out = tmp_path_factory.mktemp("uninterrupted")
  m = trojax.data.run_units(out, unit_list(), progress=False)
  assert [u["done"] for u in m["units"]] == [True] * 6 and m["units"][4]["shard"] is None
  return out


def test_resume_after_a_failed_unit_and_leftovers(tmp_path, reference):
  out = tmp_path / "run"
  with pytest.raises(RuntimeError, match="unit 3 dies"):
    trojax.data.run_units(out, unit_list(fail_at=3), progress=False)
  m = shards.read_manifest(out)
  assert [u["done"] for u in m["units"]] == [True, True, True, False, False, False]
  with pytest.raises(TrojaxError, match="unfinished, 3 of 6 units pending"):
    trojax.data.load(out)
  assert len(trojax.data.load(out, partial=True)) == 3 + 4 + 5
  # What a kill leaves: a half-written temporary of unit 3, and unit 5's shard renamed into place
  # (with other content) before the manifest recorded it.
  shards.tmp_path(out / shards.shard_name(3, "scene/3")).write_bytes(b"PK\x03\x04half")
  trojax.data.write_shard(out / shards.shard_name(5, "scene/5"), columns(99, 2))
  calls = []
  trojax.data.run_units(out, unit_list(calls=calls), progress=False)
  assert calls == [3, 4, 5]  # finished units are not redone
  assert_same_dataset(out, reference)
  calls.clear()
  trojax.data.run_units(out, unit_list(calls=calls), progress=False)
  assert calls == []


def test_resume_after_sigkill_mid_write(tmp_path, reference):
  """A real kill: the child dies (SIGKILL) while writing unit 2's shard, after units 0-1."""
  out = tmp_path / "killed"
  child = textwrap.dedent(f"""
      import os, signal, sys
      sys.path.insert(0, {str(ROOT / 'tests')!r})
      from test_dataset import unit_list
      import trojax.data
      from trojax.data import shards
      write = shards._write_npz
      def dying(f, arrays):
        if '00002-' in str(f.name):
          f.write(b'PK\\x03\\x04partial')
          f.flush()
          os.kill(os.getpid(), signal.SIGKILL)
        write(f, arrays)
      shards._write_npz = dying
      trojax.data.run_units({str(out)!r}, unit_list(), progress=False)
  """)
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  r = subprocess.run([sys.executable, "-c", child], env=env, capture_output=True, text=True, timeout=300)
  assert r.returncode == -signal.SIGKILL, r.stderr
  m = shards.read_manifest(out)
  assert [u["done"] for u in m["units"]] == [True, True, False, False, False, False]
  assert shards.tmp_path(out / shards.shard_name(2, "scene/2")).exists()
  trojax.data.run_units(out, unit_list(), progress=False)
  assert_same_dataset(out, reference)


def test_runner_refuses_another_unit_list_or_schema(tmp_path):
  units = unit_list()[:2]
  trojax.data.run_units(tmp_path, units, progress=False)
  with pytest.raises(TrojaxError, match="different unit list.*'scene/1' -> 'other'"):
    trojax.data.run_units(tmp_path, [units[0], ("other", units[1][1])], progress=False)
  with pytest.raises(TrojaxError, match="unique"):
    trojax.data.run_units(tmp_path / "x", [units[0], units[0]], progress=False)
  m = json.loads((tmp_path / shards.MANIFEST).read_text())
  (tmp_path / shards.MANIFEST).write_text(json.dumps(dict(m, schema_version=2)))
  with pytest.raises(TrojaxError, match="manifest.json: field 'schema_version' is 2"):
    trojax.data.run_units(tmp_path, units, progress=False)
  with pytest.raises(TrojaxError, match="schema_version"):
    trojax.data.load(tmp_path)


# The batch source ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def two_hands(tmp_path_factory):
  out = tmp_path_factory.mktemp("two_hands")
  trojax.data.write_shard(out / "a.npz", columns(20, 8, HAND, per_scene=4))
  trojax.data.write_shard(out / "b.npz", columns(21, 6, HAND_B, per_scene=3))
  return trojax.data.load(out)


def stream(ds, global_batch, process_count, steps, seed=3):
  """The global stream of examples, reassembled from every process's batches."""
  sources = [ds.batches(global_batch=global_batch, process_index=p, process_count=process_count,
                        seed=seed) for p in range(process_count)]
  out = {}
  for _ in range(steps):
    parts = [s.next_batch() for s in sources]
    for k in parts[0]:
      out.setdefault(k, []).extend(np.concatenate([b[k] for b in parts]))
  return {k: np.stack(v) for k, v in out.items()}


def test_stream_does_not_depend_on_batch_size_or_processes(two_hands):
  a = stream(two_hands, 6, 1, 5)  # 30 examples: two epochs and a bit of 14 rows
  b = stream(two_hands, 4, 2, 8)
  assert set(a) == set(train_data.FIELDS)
  for k in a:
    assert a[k].dtype == b[k].dtype and a[k][:30].tobytes() == b[k][:30].tobytes(), k
  src = two_hands.batches(global_batch=2, seed=3)
  for epoch in range(3):  # every epoch visits each row once, in a new order
    assert sorted(src.row(j) for j in range(14 * epoch, 14 * epoch + 14)) == list(range(14))
  assert [src.row(j) for j in range(14)] != [src.row(j) for j in range(14, 28)]
  other = two_hands.batches(global_batch=2, seed=4)
  assert [src.row(j) for j in range(14)] != [other.row(j) for j in range(14)]


def test_position_restore_continues_exactly(two_hands):
  src = two_hands.batches(global_batch=4, seed=1)
  src.next_batch(), src.next_batch()
  pos = json.loads(json.dumps(src.position()))
  want = src.next_batch()
  again = two_hands.batches(global_batch=4, seed=1)
  again.restore(pos)
  got = again.next_batch()
  for k in want:
    assert want[k].tobytes() == got[k].tobytes(), k
  with pytest.raises(TrojaxError, match="another dataset or seed"):
    two_hands.batches(global_batch=4, seed=2).restore(pos)
  with pytest.raises(TrojaxError, match="another dataset or seed"):
    two_hands[1:].batches(global_batch=4, seed=1).restore(pos)
  with pytest.raises(TrojaxError, match="data position"):
    src.restore({"source": "synthetic", "next_example": 8})


def test_batch_links_are_the_stored_grasps_kinematics(two_hands):
  src = two_hands.batches(global_batch=7, seed=5)
  batch = src.next_batch()
  train_data.check_batch(batch, 7)
  seen = set()
  for b in range(7):
    a = two_hands[src.row(b)]
    hand = trojax.load_hand(a.hand)
    seen.add(a.hand)
    f = hand.features
    T = np.asarray(trojax.forward_kinematics(hand, a.T_world_root, a.q.astype(np.float64)))[f.link_index]
    m = np.asarray(f.mask)
    np.testing.assert_allclose(batch["T_world_link"][b][m], T[m], atol=2e-6)
    np.testing.assert_array_equal(batch["T_world_link"][b][~m], np.broadcast_to(np.eye(4), T[~m].shape))
    np.testing.assert_array_equal(batch["mask"][b], m)
    np.testing.assert_allclose(batch["bps"][b], f.bps, rtol=1e-6)
    np.testing.assert_allclose(batch["kin"][b], f.kin, rtol=1e-6)
    obj, env = two_hands.clouds(src.row(b))
    assert batch["object_points"][b].tobytes() == obj.tobytes()
    assert batch["env_points"][b].tobytes() == env.tobytes()
  assert seen == {HAND, HAND_B}


def with_data(cfg, folder):
  return dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, dir=str(folder)))


def test_open_source_reads_the_dataset_folder(tmp_path, two_hands):
  cfg = config_lib.preset("tiny")
  folder = Path(two_hands.shards[0]).parent
  src = train_data.open_source(with_data(cfg, folder), global_batch=4, process_index=1, process_count=2)
  assert isinstance(src, DatasetSource) and src.seed == cfg.data.seed
  train_data.check_batch(src.next_batch(), 2)
  with pytest.raises(TrojaxError, match=r"--data .*nowhere: no such dataset"):
    train_data.open_source(with_data(cfg, tmp_path / "nowhere"), global_batch=4)
  with pytest.raises(TrojaxError, match="no manifest.json, no .npz shards and no dataset folders"):
    train_data.open_source(with_data(cfg, tmp_path), global_batch=4)


def test_split_holds_out_target_objects(two_hands):
  held = two_hands.objects[:2]
  train, test = two_hands.split(held)
  assert len(train) + len(test) == len(two_hands) and len(test) > 0
  assert set(test.objects) == set(held) and not set(train.objects) & set(held)
  tr, te = two_hands.split(fraction=0.5)
  assert set(te.objects) == {o for o in two_hands.objects if dataset_lib.held_out_hash(o) < 0.5}
  assert not set(tr.objects) & set(te.objects) and tr.split(fraction=0.5)[1].objects == ()
  assert len(two_hands.split(fraction=0.0)[1]) == 0 and len(two_hands.split(fraction=1.0)[0]) == 0
  assert sorted(len(v) for v in two_hands.by_hand().values()) == [6, 8]


# Point clouds --------------------------------------------------------------------------------

def box_surface_ratio(points, T_world_box, extents):
  """max_i |p_i| / (e_i / 2) in the box frame: 1 exactly on its surface."""
  p = (points - T_world_box[:3, 3]) @ T_world_box[:3, :3]
  return np.max(np.abs(p) / (np.asarray(extents) / 2), axis=1)


def test_clouds_are_deterministic_and_on_the_surfaces(tmp_path):
  rng = np.random.default_rng(7)
  r = rows(30, 2, per_scene=1)
  box, obstacle = "box:0.04,0.035,0.05", "box:0.05,0.04,0.03"
  T_obs = pose(rng, reach=0.1, z=(0.1, 0.15))
  r[0].update(target_id=box, scene_type="table", scene_dims=(0.6, 0.5), obstacles=[(obstacle, T_obs)])
  trojax.data.write_shard(tmp_path / "c.npz", schema.pack_rows(r))
  ds = trojax.data.load(tmp_path / "c.npz")
  a = ds[0]
  s1, s2 = a.scene(), ds.scene(0)
  assert s1.object_points.shape == (512, 3) and s1.env_points.shape == (2048, 3)
  assert s1.object_points.tobytes() == s2.object_points.tobytes()
  assert s1.env_points.tobytes() == s2.env_points.tobytes()
  assert not np.allclose(a.scene(seed=a.cloud_seed + 7).object_points, s1.object_points)
  # On the posed target box's surface.
  ratio = box_surface_ratio(s1.object_points, a.T_world_object, [0.04, 0.035, 0.05])
  np.testing.assert_allclose(ratio, 1.0, atol=1e-9)
  # Env points: on the table rectangle (z = 0) or on the obstacle box, and some on each.
  on_table = (np.abs(s1.env_points[:, 2]) < 1e-12) & (np.abs(s1.env_points[:, 0]) <= 0.3 + 1e-12) & \
      (np.abs(s1.env_points[:, 1]) <= 0.25 + 1e-12)
  on_obstacle = np.abs(box_surface_ratio(s1.env_points, T_obs, [0.05, 0.04, 0.03]) - 1) < 1e-9
  assert (on_table | on_obstacle).all() and on_table.any() and on_obstacle.any()
  # The store serves the same clouds, float32; cache files serve them after a reload.
  obj, env = ds.clouds(0)
  assert obj.dtype == np.float32 and obj.tobytes() == s1.object_points.astype(np.float32).tobytes()
  assert env.tobytes() == s1.env_points.astype(np.float32).tobytes()
  (cache,) = ds.cache_clouds(progress=False)
  assert cache == str(tmp_path / "c.clouds.npz")
  again = trojax.data.load(tmp_path / "c.npz")
  assert len(again._table.store.files) == 2
  assert again.clouds(0)[1].tobytes() == env.tobytes()
  assert again.clouds(1)[0].tobytes() == ds.clouds(1)[0].tobytes()
  # A cache of other content (here: another shard's) is not trusted.
  trojax.data.write_shard(tmp_path / "c.npz", columns(31, 2))
  assert len(trojax.data.load(tmp_path / "c.npz")._table.store.files) == 0


def test_importing_trojax_data_loads_no_simulator():
  code = ("import sys, trojax.data; bad = [m for m in ('mujoco', 'brax', 'mujoco.mjx') if m in sys.modules];"
          "assert not bad, bad")
  subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_a_folder_of_dataset_folders_loads_as_their_union(tmp_path, reference):
  """What `generate --workers` writes: one dataset folder per hand group under OUT."""
  import shutil

  units = unit_list()
  shutil.copytree(reference, tmp_path / "a")
  trojax.data.run_units(tmp_path / "b", units[:2], progress=False)
  (tmp_path / "summary.json").write_text("{}")  # the parent's own files are not shards
  both = trojax.data.load(tmp_path)
  a, b = trojax.data.load(tmp_path / "a"), trojax.data.load(tmp_path / "b")
  assert len(both) == len(a) + len(b) and len(b) > 0
  assert_columns_equal(both.select(np.arange(len(a))).columns, a.columns)
  assert set(both.shards) == set(a.shards) | set(b.shards)
  # An unfinished member makes the union unfinished, as it would be alone.
  with pytest.raises(RuntimeError, match="unit 1 dies"):
    trojax.data.run_units(tmp_path / "c", unit_list(fail_at=1), progress=False)
  with pytest.raises(TrojaxError, match="c: dataset unfinished"):
    trojax.data.load(tmp_path)
  assert len(trojax.data.load(tmp_path, partial=True)) == len(both) + 3
  (tmp_path / "empty").mkdir()
  with pytest.raises(TrojaxError, match="empty: no manifest.json, no .npz shards and no dataset folders"):
    trojax.data.load(tmp_path / "empty")
