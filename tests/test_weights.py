"""The model trojax ships (trojax.weights): found by name, within the 16-MB limit, intact, and
trained on the committed GPU dataset (its loss there far below its own initialisation's)."""

from __future__ import annotations

import dataclasses
import tarfile
from pathlib import Path

import jax
import numpy as np
import pytest

import trojax
from trojax.model import params as model_params
from trojax.train import checkpoint, config as config_lib
from trojax.train.data import split
from trojax.train.step import diffusion_loss

GPU_DATA = Path(__file__).resolve().parents[1] / "experiments" / "device" / "gpu_data.tgz"


def test_the_shipped_10m_model_loads_by_name_within_the_size_limit(tmp_path, monkeypatch):
  ckpt, meta, arrays = checkpoint.read("10M")  # checksum and manifest verified
  assert ckpt.parent == trojax.weights.path("10M") and trojax.weights.path("1B") is None
  assert sum(f.stat().st_size for f in ckpt.iterdir()) < 16_000_000
  assert meta["kind"] == "params" and meta["model_config"]["name"] == "10M"
  assert any(v.dtype == np.int8 for v in arrays.values())  # the int8 export (the docstring)
  params = trojax.load_checkpoint("10M")
  leaves = jax.tree.leaves(params)
  assert 10e6 < sum(x.size for x in leaves) < 12e6 and all(np.all(np.isfinite(x)) for x in leaves)
  # A folder of that name wins over the shipped model; an unknown name says what ships.
  monkeypatch.chdir(tmp_path)
  (tmp_path / "10M").mkdir()
  with pytest.raises(trojax.TrojaxError, match="10M: neither a checkpoint"):
    trojax.load_checkpoint("10M")
  with pytest.raises(trojax.TrojaxError, match=r"not a shipped model's name: 10M\)"):
    trojax.load_checkpoint("20M")


@pytest.fixture(scope="module")
def gpu_split(tmp_path_factory):
  """The committed GPU dataset under the shipped model's own training split."""
  root = tmp_path_factory.mktemp("gpu_data")
  with tarfile.open(GPU_DATA) as t:
    t.extractall(root, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
  _, meta, _ = checkpoint.read("10M")
  cfg = config_lib.from_dict(config_lib.TrainConfig, meta["train_config"])
  cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, dir=str(root / "runs" / "gpu")))
  return cfg, split(cfg)


def test_the_shipped_model_beats_its_initialisation_on_training_and_held_out_objects(gpu_split):
  """Measured (CPU, 2026-12-22, experiments/loss_curve.py): loss ~0.085 on training rows and
  ~0.21 on held-out objects' rows, against ~1.97 for the initialisation."""
  cfg, (train, held) = gpu_split
  assert (len(train), len(held)) == (1016, 79)  # the split trojax.weights describes
  trained = trojax.load_checkpoint("10M")
  untrained = jax.jit(lambda k: model_params.init(trained.config, key=k))(jax.random.key(cfg.seed))
  loss = jax.jit(lambda p, b, k: diffusion_loss(p.denoiser, p, b, k)[0])
  for view in (train, held):
    batches = view.batches(global_batch=8, seed=cfg.data.seed)
    pairs = [(batches.next_batch(), jax.random.key(i)) for i in range(2)]
    lt = np.mean([float(loss(trained, b, k)) for b, k in pairs])
    lu = np.mean([float(loss(untrained, b, k)) for b, k in pairs])
    assert lt < 0.25 * lu, (len(view), lt, lu)
