"""trojax.data.generate's bookkeeping: subsets per kind, and a folder resumes only under its config."""

from __future__ import annotations

import dataclasses
import json

import pytest

import trojax
from trojax.data import generate
from trojax.data.objects import parse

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
