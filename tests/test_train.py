"""trojax.train: config, synthetic data, checkpoints, exact resume, skipped steps, sharding, CLI.

The expensive part is compiling the tiny preset's step (tens of seconds on two cores); every
in-process test uses one config shape so they share one compilation (`step.compiled` is cached).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

import trojax
from trojax import model
from trojax.train import checkpoint, config as config_lib, data, evaluate
from trojax.train.__main__ import main as cli_main
from trojax.train.config import LogConfig, TrainConfig
from trojax.train.loop import train
from trojax.train.synthetic import SyntheticSource

ROOT = Path(__file__).resolve().parents[1]


def small(**fields) -> TrainConfig:
  """The tiny preset cut down for tests: 2 hands, batch 4, logging every step, no evaluation,
  and a schedule fixed independently of `steps` (so runs of different lengths share it)."""
  cfg = config_lib.preset("tiny")
  cfg = dataclasses.replace(
      cfg, batch_per_device=4, data=dataclasses.replace(cfg.data, hands=2, objects=8, prefetch=1),
      optim=dataclasses.replace(cfg.optim, warmup_steps=2, decay_steps=8),
      eval=dataclasses.replace(cfg.eval, every=0), log=LogConfig(every=1, progress=False),
      checkpoint=dataclasses.replace(cfg.checkpoint, every=1, keep=2))
  return dataclasses.replace(cfg, **fields)


def leaves_equal(a, b) -> bool:
  return all(np.array_equal(np.asarray(x), np.asarray(y))
             for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


# Config ---------------------------------------------------------------------------------------

def test_config_overrides_round_trip_and_presets():
  cfg = config_lib.apply_overrides(config_lib.preset("10M"), config_lib.parse_overrides(
      ["--optim.lr=3e-4", "--steps", "1_000", "--data.stand_off=0.01,0.02", "--dtype=float32",
       "--optim.clip_norm=none", "--log.progress=false"]))
  assert cfg.optim.lr == 3e-4 and cfg.steps == 1000 and cfg.data.stand_off == (0.01, 0.02)
  assert cfg.optim.clip_norm is None and cfg.log.progress is False
  assert cfg.model_config().denoiser.dtype == "float32" and cfg.batch_per_device == 48
  assert cfg.adamw().decay_steps == 1000 and cfg.adamw().warmup_steps == 1000
  assert config_lib.from_dict(TrainConfig, json.loads(json.dumps(config_lib.to_dict(cfg)))) == cfg
  for name, c in config_lib.presets().items():
    mc = c.model_config()
    assert config_lib.from_dict(model.ModelConfig, json.loads(json.dumps(config_lib.to_dict(mc)))) == mc
    assert c.stage == "diffusion" and (name == "tiny" or c.batch_per_device == 48)
  with pytest.raises(trojax.TrojaxError, match="no such config field"):
    config_lib.apply_overrides(cfg, {"optim.learning_rate": "1"})
  with pytest.raises(trojax.TrojaxError, match="stage"):
    config_lib.replace(cfg, "stage", "pretrain")
  with pytest.raises(trojax.TrojaxError, match="steps"):
    config_lib.apply_overrides(cfg, {"steps": "ten"})


# Synthetic data -------------------------------------------------------------------------------

def test_synthetic_source_is_deterministic_and_geometric():
  cfg = small().data
  a = SyntheticSource(cfg, global_batch=4)
  batch = a.next_batch()
  data.check_batch(batch, 4)
  assert batch["T_world_link"].shape == (4, 25, 4, 4) and batch["object_points"].dtype == np.float32
  again = SyntheticSource(cfg, global_batch=4).next_batch()
  assert all(np.array_equal(batch[k], again[k]) for k in batch)
  # Process 1 of 2 makes rows 2..3 of the same global batch; restore continues the stream.
  half = SyntheticSource(cfg, global_batch=4, process_index=1, process_count=2).next_batch()
  assert np.array_equal(half["T_world_link"], batch["T_world_link"][2:])
  second = a.next_batch()
  b = SyntheticSource(cfg, global_batch=4)
  b.restore(a.position())
  assert not np.array_equal(b.next_batch()["object_points"], second["object_points"])
  b.restore({"source": "synthetic", "next_example": 4})
  assert np.array_equal(b.next_batch()["object_points"], second["object_points"])
  with pytest.raises(trojax.TrojaxError, match="data position"):
    b.restore({"shard": 3})
  # Geometry: the object rests on z = 0; graph links sit around it (not far away, not the padding).
  for i in range(4):
    obj, m = batch["object_points"][i], batch["mask"][i]
    assert abs(obj[:, 2].min()) < 1e-6 and np.all(batch["env_points"][i][:, 2] == 0)
    t = batch["T_world_link"][i][m][:, :3, 3]
    d = np.linalg.norm(t - obj.mean(axis=0), axis=-1)
    assert d.max() < 0.5 and np.allclose(batch["T_world_link"][i][~m], np.eye(4))
  # The palm faces the object: +z of the palm frame points toward the object's centre.
  rng = np.random.default_rng(0)
  T = trojax.train.synthetic.palm_pose(rng, batch["object_points"][0].astype(np.float64), (0.0, 0.02))
  to_centre = batch["object_points"][0].mean(axis=0) - T[:3, 3]
  assert np.dot(T[:3, 2], to_centre / np.linalg.norm(to_centre)) > 0.999


def test_data_dir_without_a_dataset_is_a_clear_error(tmp_path):
  with pytest.raises(trojax.TrojaxError, match="--data"):
    data.open_source(small(data=dataclasses.replace(small().data, dir=str(tmp_path))), global_batch=4)
  assert cli_main(["--preset", "tiny", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "o"),
                   "--log.progress=false"]) == 2


def test_a_dataset_with_no_annotations_says_so(tmp_path):
  """What a GPU data run cut short leaves (2026-12-17): every unit done, none with a scene kept."""
  from trojax.data import schema, shards

  unit = {"name": "allegro/sphere:0.04", "done": True, "shard": None, "rows": 0, "digest": None, "info": {}}
  (tmp_path / shards.MANIFEST).write_text(json.dumps(
      {"format": shards.MANIFEST_FORMAT, "schema_version": schema.SCHEMA_VERSION, "units": [unit]}))
  with pytest.raises(trojax.TrojaxError, match=r"^--data \S+: no annotations yet") as e:
    data.open_source(small(data=dataclasses.replace(small().data, dir=str(tmp_path))), global_batch=4)
  assert str(e.value).count("--data") == 1


# Checkpoints (no training needed) -------------------------------------------------------------

def params_checkpoint(directory, params, step=1):
  meta = {"kind": "train", "step": step, "model_config": config_lib.to_dict(params.config)}
  arrays = {"params/" + k: v for k, v in checkpoint.flatten(params).items()}
  return checkpoint.save(directory, arrays, meta, keep=2)


def random_params(preset="tiny", seed=3):
  """Params of the preset's shapes from numpy (eager model.init compiles every op: slow)."""
  rng = np.random.default_rng(seed)
  return jax.tree.map(lambda s: rng.standard_normal(s.shape).astype(s.dtype), model.shapes(preset))


def test_checkpoint_files_atomic_keep_and_corruption(tmp_path):
  params = random_params()
  ck = tmp_path / "run" / "checkpoints"
  paths = [params_checkpoint(ck, params, step) for step in (1, 2, 3)]
  assert [p.name for p in checkpoint.checkpoints(ck)] == ["step_000000002", "step_000000003"]
  assert not list(ck.glob(".tmp-*")) and not paths[0].exists()
  for where in (tmp_path / "run", ck, paths[-1]):  # run folder, checkpoints folder, one checkpoint
    loaded = trojax.load_checkpoint(where)
    assert loaded.config == params.config and leaves_equal(loaded, params)
  # bfloat16 export: about half the bytes, loads as float32 rounded to bfloat16.
  exported = checkpoint.export(paths[-1], tmp_path / "ship")
  small_params = trojax.load_checkpoint(exported)
  assert (exported / "arrays.npz").stat().st_size < 0.6 * (paths[-1] / "arrays.npz").stat().st_size
  w, w16 = params.denoiser["link_in"]["w"], small_params.denoiser["link_in"]["w"]
  assert w16.dtype == np.float32 and np.allclose(w, w16, rtol=1e-2, atol=1e-3) and not np.array_equal(w, w16)
  # int8 export: every weight within half a step of its column's scale (float64 numpy reference),
  # a quarter of the bytes; vectors as in bfloat16; an int8 export re-exports
  # to the same values.
  ship8 = checkpoint.export(paths[-1], tmp_path / "ship8", dtype="int8")
  p8 = trojax.load_checkpoint(ship8)
  assert (ship8 / "arrays.npz").stat().st_size < 0.3 * (paths[-1] / "arrays.npz").stat().st_size
  for name, w in (("layers", params.denoiser["layers"]), ("link_in", params.denoiser["link_in"])):
    for a, b in zip(jax.tree.leaves(w), jax.tree.leaves(p8.denoiser[name])):
      a = np.asarray(a, np.float64)
      if a.ndim < 2:
        assert np.allclose(a, b, rtol=1e-2, atol=1e-3)
        continue
      step = np.abs(a).max(axis=-2, keepdims=True) / 127
      assert b.dtype == np.float32 and np.all(np.abs(b - a) <= step / 2 * (1 + 1e-5))
      if a.shape[-2] >= 32:  # real levels, not a collapsed column
        assert len(np.unique(np.asarray(b)[..., 0])) > 16
  again = trojax.load_checkpoint(checkpoint.export(ship8, tmp_path / "ship8b", dtype="int8"))
  assert all(np.allclose(x, y, rtol=1e-6, atol=0) for x, y in zip(jax.tree.leaves(again), jax.tree.leaves(p8)))
  with pytest.raises(trojax.TrojaxError, match="export dtype"):
    checkpoint.export(paths[-1], tmp_path / "bad", dtype="int4")
  # Corruption: one flipped byte, a truncated manifest, a checkpoint of another model, no file.
  blob = bytearray((paths[-1] / "arrays.npz").read_bytes())
  blob[len(blob) // 2] ^= 0xFF
  (paths[-1] / "arrays.npz").write_bytes(bytes(blob))
  with pytest.raises(trojax.TrojaxError, match="checksum mismatch"):
    trojax.load_checkpoint(ck)
  meta = (paths[1] / "meta.json").read_text()
  (paths[1] / "meta.json").write_text(meta[: len(meta) // 2])
  with pytest.raises(trojax.TrojaxError, match="corrupted"):
    trojax.load_checkpoint(paths[1])
  other = params_checkpoint(tmp_path / "other", params)
  meta = json.loads((other / "meta.json").read_text())
  meta["model_config"]["denoiser"]["dim"] = 32
  (other / "meta.json").write_text(json.dumps(meta))
  with pytest.raises(trojax.TrojaxError, match="model config mismatch"):
    trojax.load_checkpoint(other)
  with pytest.raises(trojax.TrojaxError, match="no such file"):
    trojax.load_checkpoint(tmp_path / "nothing")


# Training in process (one compilation) --------------------------------------------------------

@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
  return train(small(steps=4), tmp_path_factory.mktemp("a"))


def test_resume_continues_bit_for_bit(uninterrupted, tmp_path):
  first = train(small(steps=2), tmp_path)
  assert first.step == 2 and first.losses == uninterrupted.losses[:2]
  with pytest.raises(trojax.TrojaxError, match="--resume"):
    train(small(steps=4), tmp_path)  # checkpoints there, no --resume
  with pytest.raises(trojax.TrojaxError, match="optim.lr"):
    train(small(steps=4, optim=dataclasses.replace(small().optim, lr=5e-4)), tmp_path, resume=True)
  second = train(small(steps=4), tmp_path, resume=True)
  assert second.step == 4 and second.losses == uninterrupted.losses[2:]
  assert leaves_equal(second.params, uninterrupted.params)
  assert [p.name for p in checkpoint.checkpoints(tmp_path / "checkpoints")] == \
      ["step_000000003", "step_000000004"]
  log = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
  steps = [r for r in log if r["kind"] == "train"]
  assert [r["step"] for r in steps] == [1, 2, 3, 4]
  assert all({"loss", "lr", "grad_norm", "samples_per_s", "mse_pos"} <= set(r) for r in steps)


def test_time_limit_stops_with_a_checkpoint_and_resumes_exactly(uninterrupted, tmp_path):
  cut = train(small(steps=4, time_limit_s=1e-9), tmp_path)  # over budget after the first step
  assert cut.step == 1 and cut.losses == uninterrupted.losses[:1]
  assert cut.checkpoint is not None and cut.checkpoint.name == "step_000000001"
  assert "time limit" in (tmp_path / "log.jsonl").read_text()
  rest = train(small(steps=4), tmp_path, resume=True)
  assert rest.step == 4 and rest.losses == uninterrupted.losses[1:]
  assert leaves_equal(rest.params, uninterrupted.params)
  with pytest.raises(trojax.TrojaxError, match="time_limit_s"):
    small(time_limit_s=-1.0)


def test_a_stop_rule_ends_the_call_like_the_time_limit_and_resumes_exactly(uninterrupted, tmp_path):
  """The main job's rule (past its deadline and the evaluator compiled): asked after every step,
  it stops the call with a checkpoint of that step; a resume continues bit for bit."""
  asked = []
  cut = train(small(steps=4), tmp_path, stop=lambda: asked.append(1) or len(asked) == 2)
  assert cut.step == 2 and cut.losses == uninterrupted.losses[:2] and cut.checkpoint.name == "step_000000002"
  assert "stop rule: stopped at step 2 of 4" in (tmp_path / "log.jsonl").read_text()
  rest = train(small(steps=4), tmp_path, resume=True)
  assert rest.step == 4 and rest.losses == uninterrupted.losses[2:]
  assert leaves_equal(rest.params, uninterrupted.params)


def test_an_evaluation_that_spends_the_budget_ends_the_call_there(tmp_path, monkeypatch):
  """The clock stands still while training and jumps 100 s in the evaluation at step 2: the run
  stops at step 2 with a checkpoint and one evaluation, not one step and a second evaluation later."""
  from trojax.train import loop

  now = [0.0]
  monkeypatch.setattr(loop.time, "monotonic", lambda: now[0])
  calls = []

  def evaluator(params, step):
    calls.append(step)
    now[0] += 100.0
    return {"success_rate": 0.5}

  cfg = small(steps=4, time_limit_s=50.0, eval=dataclasses.replace(small().eval, every=2),
              checkpoint=dataclasses.replace(small().checkpoint, every=3))
  cut = train(cfg, tmp_path, evaluator=evaluator)
  assert calls == [2] and cut.step == 2 and cut.checkpoint.name == "step_000000002"
  log = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
  (ev,) = [r for r in log if r["kind"] == "eval"]
  assert ev["step"] == 2 and ev["eval_s"] == 100.0 and all("elapsed_s" in r for r in log)
  assert "time limit" in log[-1]["message"]


def test_every_evaluated_state_is_checkpointed_before_its_evaluation(tmp_path):
  """Checkpoints every 100 steps, evaluations every 2: each evaluation finds its state on disk."""
  found = []

  def evaluator(params, step):
    found.append(checkpoint.latest(tmp_path / "checkpoints").name)
    return {"success_rate": 0.0}

  cfg = small(steps=5, eval=dataclasses.replace(small().eval, every=2),
              checkpoint=dataclasses.replace(small().checkpoint, every=100, keep=5))
  train(cfg, tmp_path, evaluator=evaluator)
  assert found == ["step_000000002", "step_000000004", "step_000000005"]
  assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == found


class Planted:
  """A source that replaces the object cloud of chosen batches with NaN."""

  def __init__(self, source, bad):
    self.source, self.bad, self.count = source, bad, 0

  def next_batch(self):
    batch = self.source.next_batch()
    if self.bad(self.count):
      batch = {**batch, "object_points": np.full_like(batch["object_points"], np.nan)}
    self.count += 1
    return batch

  def position(self):
    return self.source.position()

  def restore(self, position):
    self.source.restore(position)


def test_nan_batch_is_skipped_and_counted(uninterrupted, tmp_path):
  cfg = small(steps=3)
  source = Planted(SyntheticSource(cfg.data, global_batch=4), lambda i: i == 1)
  r = train(cfg, tmp_path / "one", source=source)
  assert r.skipped == 1 and r.losses[1] is None and r.losses[0] == uninterrupted.losses[0]
  assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(r.params))
  meta = json.loads((checkpoint.latest(tmp_path / "one" / "checkpoints") / "meta.json").read_text())
  assert meta["skipped"] == 1
  log = (tmp_path / "one" / "log.jsonl").read_text()
  assert "step skipped" in log
  always = Planted(SyntheticSource(cfg.data, global_batch=4), lambda i: True)
  with pytest.raises(trojax.TrojaxError, match="3 consecutive steps"):
    train(small(steps=10, max_bad_steps=2), tmp_path / "all", source=always)


def test_vqvae_stage_then_frozen_in_diffusion(uninterrupted, tmp_path):
  from trojax.train.loop import _fresh

  untrained = _fresh(small()).params.vqvae
  vq = train(small(stage="vqvae", steps=2), tmp_path / "vq")
  assert vq.skipped == 0 and not leaves_equal(vq.params.vqvae, untrained)
  dm = train(small(steps=1, init=str(tmp_path / "vq")), tmp_path / "dm")
  assert leaves_equal(dm.params.vqvae, vq.params.vqvae)  # frozen in the diffusion stage
  assert not leaves_equal(dm.params.denoiser, vq.params.denoiser)


# Subprocesses: four forced host devices, and the command line ---------------------------------

SHARDED = textwrap.dedent("""
    import json, sys, jax
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_train import small
    from trojax.train import shard
    from trojax.train.loop import train
    assert jax.device_count() == 4, jax.devices()
    rows = shard.put_batch(shard.make_mesh(), {{"x": np.zeros((4, 3), np.float32)}})["x"]
    assert [s.data.shape for s in rows.addressable_shards] == [(1, 3)] * 4
    print(json.dumps(train(small(steps=2, batch_per_device=1), {out!r}).losses))
""")


def subprocess_env(**extra):
  env = {**os.environ, "JAX_PLATFORMS": "cpu", **extra}
  env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in [env.get("PYTHONPATH")] if p])
  return env


def test_sharded_four_devices_match_one(uninterrupted, tmp_path):
  """Global batch 4: one row on each of 4 forced host devices there, 4 rows on 1 device here
  (the `uninterrupted` run); the same examples, keys and schedule, so the same losses."""
  script = SHARDED.format(tests=str(ROOT / "tests"), out=str(tmp_path / "four"))
  env = subprocess_env(XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_ENABLE_X64="1")
  res = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                       timeout=600, cwd=tmp_path)
  assert res.returncode == 0, res.stderr[-3000:]
  four = json.loads(res.stdout.strip().splitlines()[-1])
  assert None not in four
  np.testing.assert_allclose(four, uninterrupted.losses[:2], rtol=1e-5)


def test_command_line_end_to_end(tmp_path):
  out = tmp_path / "run"
  res = subprocess.run([sys.executable, "-m", "trojax.train", "--preset", "tiny", "--steps", "5",
                        "--out", str(out), "--eval.every=0"], env=subprocess_env(),
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
  assert res.returncode == 0, res.stderr[-3000:]
  assert "to step 5" in res.stdout
  records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
  assert [r["step"] for r in records if r["kind"] == "train"] == [5]  # every 10 steps, and the last
  params = trojax.load_checkpoint(out)
  assert params.config == model.preset("tiny")
  # The evaluation hook on the loaded parameters: trojax.sample on a held-out scene.
  cfg = config_lib.preset("tiny")
  cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, every=1, scenes=1, grasps=2))
  metrics = evaluate.make(cfg)(params, 5)
  assert metrics["finite"] == 1.0 and np.isfinite(metrics["ik_error_mean"])
  held_out = dataclasses.replace(cfg.data, hands=cfg.eval.hands)  # the evaluator's: one program
  scene, hand = SyntheticSource(held_out, global_batch=1, held_out=True).scene(0)
  grasps = trojax.sample(params, scene, hand, num_grasps=2, key=jax.random.key(0))
  assert grasps.q.shape == (2, hand.num_joints) and np.all(np.isfinite(np.asarray(grasps.T_world_root)))


def test_main_job_summary_is_strict_json_and_says_why_grasps_failed():
  from trojax.train.log import jsonable
  from trojax.train.main_job import summary_line

  metrics = {"success_rate": 0.0, "grasps": 16, "diversity": float("nan"), "data_success_rate": 1.0,
             "fail_penetration_env": 8, "fail_penetration_object": np.int64(8)}
  line = summary_line(metrics, {"data_s": 147.2, "eval_s": 127.7})
  assert "diversity n/a" in line and "nan" not in line.lower()
  assert "failed: penetration_env 8, penetration_object 8" in line and "data_s 147 s" in line

  def refuse(name):
    raise ValueError(f"non-standard JSON constant {name}")
  text = json.dumps(jsonable({"eval": metrics, "t": [np.float32(np.inf), 1.5]}))
  back = json.loads(text, parse_constant=refuse)
  assert back["eval"]["diversity"] is None and back["t"] == [None, 1.5]
  assert back["eval"]["fail_penetration_object"] == 8
  assert "diversity 0.25" in summary_line({**metrics, "diversity": 0.25}, {})
  assert "before relaxing: 6.2%)" in summary_line({**metrics, "unrelaxed_success_rate": 1 / 16}, {})
  both = summary_line({**metrics, "unrelaxed_success_rate": 1 / 16, "closed_success_rate": 0.875}, {})
  assert "(as sampled, before relaxing: 6.2%; its fingers closed to contact: 87.5%)" in both


def test_the_split_note_names_hands_that_are_only_held_out():
  """The 2026-12-21 GPU run's split: one held-out object carried every hand's rows."""
  from types import SimpleNamespace as View

  class Split(View):
    def __len__(self):
      return self.n

  train = Split(n=27, objects=("b", "c", "d", "e"), hands=(("barrett", ""), ("shadow", "")))
  held = Split(n=33, objects=("a",), hands=(("allegro", ""), ("barrett", ""), ("schunk_svh", ""), ("shadow", "")))
  line = data.describe_split(train, held)
  assert line == ("data split: 27 training annotations on 4 objects, 33 held out (55%) on 1; training hands "
                  "barrett, shadow; held out only, never trained on: allegro, schunk_svh")
  assert "never trained on" not in data.describe_split(train, Split(n=3, objects=("a",), hands=(("shadow", ""),)))
