"""Training configuration: frozen dataclasses, presets, command-line overrides, JSON round trip.

A run is one `TrainConfig`. Presets (`presets()`) give one per model size: `tiny` (CPU), `10M`,
`50M`, `0.2B`, `1B` (supplementary Table 2); the recipe of supplementary C is the default for the
GPU sizes: AdamW, lr 1e-4, 1000 warm-up steps, clipping 1.0, bf16 matmuls, batch 48 per device.
After warm-up the learning rate follows a cosine to 0.1 lr at the last step (`decay="cosine"`;
the paper does not say which decay it used) or stays flat (`decay="constant"`).

Overrides address any field by its dotted name, `--optim.lr=3e-4 --data.hands=32 --steps=500`
(`apply_overrides`); values are parsed by the field's type (tuples comma-separated, `none` for an
optional field). The same typed walk turns a config into JSON and back (`to_dict`, `from_dict`),
which is how checkpoints store it, so a checkpoint never depends on what a preset says today.
"""

from __future__ import annotations

import dataclasses
import types
import typing

from trojax.errors import TrojaxError
from trojax.model.presets import ModelConfig, preset as model_preset
from trojax.optim import AdamWConfig

STAGES = ("diffusion", "vqvae")


@dataclasses.dataclass(frozen=True)
class DataConfig:
  dir: str | None = None  # --data DIR: issue 5's dataset via trojax.data.load; None = synthetic
  hands: int = 8  # synthetic: procedural hands in the training pool ('procedural:SEED')
  hand_seed: int = 0  # synthetic: the pool is procedural:hand_seed .. hand_seed + hands - 1
  library_hands: tuple[str, ...] = ()  # synthetic: library hands added to the pool (fetched)
  objects: int = 64  # synthetic: primitive objects in the pool
  seed: int = 0  # synthetic: example j is drawn from numpy default_rng((seed, j))
  object_points: int = 512  # points on the target object (supplementary C)
  env_points: int = 2048  # points on the environment (supplementary C)
  stand_off: tuple[float, float] = (0.0, 0.04)  # palm face beyond the object's extreme, metres
  prefetch: int = 2  # batches prepared ahead on a host thread (0: none)
  held_out: tuple[str, ...] = ()  # dataset: target ids kept out of training (evaluated on)
  held_out_fraction: float = 0.1  # dataset, when held_out is empty: Dataset.split's hash rule


@dataclasses.dataclass(frozen=True)
class EvalConfig:
  every: int = 0  # steps between evaluations (and one at the end), each after a checkpoint; 0 = never
  kind: str = "synthetic"  # a name in trojax.train.evaluate.EVALUATORS ("mjx": held-out dataset objects in MJX)
  hands: int = 2  # held-out procedural hands (seeds 1_000_000 + i, disjoint from training)
  scenes: int = 4  # held-out synthetic scenes per hand
  grasps: int = 8  # grasps sampled per scene
  ik_seeds: int = 8  # IK initialisations per grasp (supplementary C)
  data_reference: bool = True  # mjx: also check held-out dataset grasps once (data_success_rate)
  # mjx: relax each sampled grasp that the check would reject at once for penetration, as stage
  # 1's are (trojax.sim.relax: fingers opened and the wrist backed off until it starts clear of
  # the object and the environment), before the check; the others go as sampled.
  # unrelaxed_success_rate reports the grasps as sampled.
  relax: bool = True
  # mjx: also check (in C MuJoCo) the checked grasps with each finger then closed from its checked
  # q until it touches the target's hull (trojax.sim.grasps.close_until_contact):
  # closed_success_rate, the model's wrist poses under a simple grasp controller (its q replaced).
  close: bool = True


@dataclasses.dataclass(frozen=True)
class CheckpointConfig:
  every: int = 1000  # steps between checkpoints (and one at the end and at every evaluation)
  keep: int = 3  # the last `keep` checkpoints are kept


@dataclasses.dataclass(frozen=True)
class LogConfig:
  every: int = 50  # steps between log lines (loss averaged over them)
  progress: bool = True  # tqdm progress bar on stderr


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  preset: str = "10M"  # model preset (trojax.model.presets)
  stage: str = "diffusion"  # "vqvae" (patch encoder on the clouds) or "diffusion" (the denoiser)
  steps: int = 100_000  # total optimiser steps (skipped ones included)
  batch_per_device: int = 48  # supplementary C; the global batch is this times the device count
  seed: int = 0  # parameter initialisation and the per-step diffusion noise
  dtype: str | None = None  # denoiser matmul dtype override ("float32", "bfloat16"); None = preset's
  init: str | None = None  # checkpoint whose parameters start this run (the pretrained VQ-VAE)
  decay: str = "cosine"  # learning rate after warm-up: "cosine" (to the last step) or "constant"
  max_bad_steps: int = 20  # consecutive non-finite steps before training stops
  time_limit_s: float = 0.0  # wall-clock budget of one call (0: none); then checkpoint, evaluate, stop
  optim: AdamWConfig = AdamWConfig()
  data: DataConfig = DataConfig()
  eval: EvalConfig = EvalConfig()
  checkpoint: CheckpointConfig = CheckpointConfig()
  log: LogConfig = LogConfig()

  def __post_init__(self):
    if self.stage not in STAGES:
      raise TrojaxError(f"stage: expected one of {STAGES}, got {self.stage!r}")
    if self.decay not in ("cosine", "constant"):
      raise TrojaxError(f"decay: expected 'cosine' or 'constant', got {self.decay!r}")
    for name in ("steps", "batch_per_device", "checkpoint.keep", "checkpoint.every", "log.every",
                 "max_bad_steps"):
      v = get(self, name)
      if v < 1:
        raise TrojaxError(f"{name}: must be at least 1, got {v}")
    if not self.time_limit_s >= 0:
      raise TrojaxError(f"time_limit_s: must be >= 0 seconds, got {self.time_limit_s}")
    if self.dtype not in (None, "float32", "bfloat16"):
      raise TrojaxError(f"dtype: expected 'float32' or 'bfloat16', got {self.dtype!r}")

  def model_config(self) -> ModelConfig:
    cfg = model_preset(self.preset)
    if self.dtype is not None:
      cfg = dataclasses.replace(cfg, denoiser=dataclasses.replace(cfg.denoiser, dtype=self.dtype))
    return cfg

  def adamw(self) -> AdamWConfig:
    """The optimiser config with the decay resolved (cosine over `steps` unless set explicitly)."""
    if self.decay == "cosine" and self.optim.decay_steps is None:
      return dataclasses.replace(self.optim, decay_steps=self.steps)
    return self.optim


# Presets --------------------------------------------------------------------------------------

def presets() -> dict[str, TrainConfig]:
  """Name -> TrainConfig. Step counts of the GPU sizes are placeholders until the dataset exists
  (the paper trains "to cover the dataset"); override `--steps`."""
  gpu = lambda name, steps, hands: TrainConfig(
      preset=name, steps=steps, data=DataConfig(hands=hands, objects=1024),
      eval=EvalConfig(every=2000, hands=4, scenes=8, grasps=16),
      checkpoint=CheckpointConfig(every=1000, keep=3), log=LogConfig(every=50))
  return {
      # CPU: minutes, not hours. A larger learning rate and a short warm-up for the short run;
      # batch 8 (not 48) keeps a step near a quarter second on two cores.
      "tiny": TrainConfig(
          preset="tiny", steps=300, batch_per_device=8,
          optim=AdamWConfig(lr=1e-3, warmup_steps=30), data=DataConfig(hands=4, objects=32),
          eval=EvalConfig(every=150, hands=1, scenes=2, grasps=4),
          checkpoint=CheckpointConfig(every=100, keep=3), log=LogConfig(every=10)),
      "10M": gpu("10M", 50_000, 64),
      "50M": gpu("50M", 100_000, 64),
      "0.2B": gpu("0.2B", 200_000, 128),
      "1B": gpu("1B", 300_000, 128),
  }


def preset(name: str) -> TrainConfig:
  table = presets()
  if name not in table:
    raise TrojaxError(f"unknown training preset {name!r}; presets are {', '.join(table)}")
  return table[name]


# Dotted access, overrides ---------------------------------------------------------------------

def _hints(cls) -> dict:
  return typing.get_type_hints(cls)


def field_names(cls, prefix: str = "") -> list[str]:
  """Every leaf field as a dotted name ('optim.lr', 'data.hands', ...)."""
  out = []
  for f in dataclasses.fields(cls):
    tp = _hints(cls)[f.name]
    if dataclasses.is_dataclass(tp):
      out += field_names(tp, prefix + f.name + ".")
    else:
      out.append(prefix + f.name)
  return out


def get(cfg, name: str):
  for part in name.split("."):
    cfg = getattr(cfg, part)
  return cfg


def _optional(tp):
  """(inner type, allows None) of `X | None`, or (tp, False)."""
  if typing.get_origin(tp) in (typing.Union, types.UnionType):
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    return (args[0] if len(args) == 1 else tp), type(None) in typing.get_args(tp)
  return tp, False


def _item_types(tuple_tp, n: int) -> list:
  """Item types of `tuple[T, ...]` (n of them) or of a fixed `tuple[A, B]`."""
  args = typing.get_args(tuple_tp)
  return [args[0]] * n if args[1:] == (Ellipsis,) else list(args)


def parse_value(tp, text: str, name: str):
  """Command-line text -> a value of type `tp`."""
  inner, nullable = _optional(tp)
  if nullable and text.strip().lower() in ("none", "null", ""):
    return None
  try:
    if typing.get_origin(inner) is tuple:
      items = [t.strip() for t in text.split(",") if t.strip()]
      types_ = _item_types(inner, len(items))
      if len(types_) != len(items):
        raise ValueError(f"expected {len(types_)} comma-separated values")
      return tuple(parse_value(t, x, name) for t, x in zip(types_, items))
    if inner is bool:
      low = text.strip().lower()
      if low not in ("1", "0", "true", "false", "yes", "no"):
        raise ValueError("expected true or false")
      return low in ("1", "true", "yes")
    if inner is int:
      return int(text.replace("_", ""))
    if inner is float:
      return float(text)
    if inner is str:
      return text
  except ValueError as e:
    raise TrojaxError(f"--{name}={text!r}: {e}") from None
  raise TrojaxError(f"--{name}: fields of type {tp} cannot be set from the command line")


def replace(cfg, name: str, value):
  """A copy of `cfg` with the dotted field `name` set to `value`."""
  head, _, rest = name.partition(".")
  names = {f.name for f in dataclasses.fields(cfg)}
  if head not in names:
    raise TrojaxError(f"unknown config field {name!r}")
  if rest:
    return dataclasses.replace(cfg, **{head: replace(getattr(cfg, head), rest, value)})
  return dataclasses.replace(cfg, **{head: value})


def apply_overrides(cfg: TrainConfig, overrides: dict[str, str]) -> TrainConfig:
  """{'optim.lr': '3e-4', ...} (command-line text) -> a new config; unknown names are errors."""
  valid = field_names(type(cfg))
  for name, text in overrides.items():
    if name not in valid:
      raise TrojaxError(f"--{name}: no such config field; fields are {', '.join(valid)}")
    parent = get(cfg, name.rpartition(".")[0]) if "." in name else cfg
    tp = _hints(type(parent))[name.rpartition(".")[2]]
    cfg = replace(cfg, name, parse_value(tp, text, name))
  return cfg


def parse_overrides(tokens: list[str]) -> dict[str, str]:
  """['--optim.lr=3e-4', '--steps', '10'] -> {'optim.lr': '3e-4', 'steps': '10'}."""
  out, i = {}, 0
  while i < len(tokens):
    tok = tokens[i]
    if not tok.startswith("--") or len(tok) == 2:
      raise TrojaxError(f"unexpected argument {tok!r}: overrides look like --key.sub=value")
    key, eq, value = tok[2:].partition("=")
    if not eq:
      if i + 1 >= len(tokens) or tokens[i + 1].startswith("--"):
        raise TrojaxError(f"--{key}: missing value (write --{key}=VALUE)")
      value, i = tokens[i + 1], i + 1
    out[key.replace("-", "_")] = value
    i += 1
  return out


# JSON round trip ------------------------------------------------------------------------------

def to_dict(cfg) -> dict:
  return dataclasses.asdict(cfg)


def _convert(tp, value, name: str):
  inner, nullable = _optional(tp)
  if value is None:
    if nullable:
      return None
    raise TrojaxError(f"config field {name!r} may not be null")
  if dataclasses.is_dataclass(inner):
    return from_dict(inner, value, prefix=name + ".")
  if typing.get_origin(inner) is tuple:
    items = list(value)
    types_ = _item_types(inner, len(items))
    if len(types_) != len(items):
      raise TrojaxError(f"config field {name!r}: expected {len(types_)} items, got {len(items)}")
    return tuple(_convert(t, v, name) for t, v in zip(types_, items))
  ok = {bool: lambda v: isinstance(v, bool),
        int: lambda v: isinstance(v, int) and not isinstance(v, bool),
        float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
        str: lambda v: isinstance(v, str)}
  if inner in ok:
    if not ok[inner](value):
      raise TrojaxError(f"config field {name!r}: expected {inner.__name__}, got {value!r}")
    return float(value) if inner is float else value
  raise TrojaxError(f"config field {name!r}: unsupported type {tp}")


def from_dict(cls, d: dict, *, prefix: str = ""):
  """Inverse of `to_dict` for any config dataclass (TrainConfig, ModelConfig, ...)."""
  if not isinstance(d, dict):
    raise TrojaxError(f"config {prefix.rstrip('.') or cls.__name__}: expected an object, got {d!r}")
  hints = _hints(cls)
  names = {f.name for f in dataclasses.fields(cls)}
  unknown = set(d) - names
  if unknown:
    raise TrojaxError(f"config {prefix.rstrip('.') or cls.__name__}: unknown fields {sorted(unknown)}")
  kwargs = {n: _convert(hints[n], v, prefix + n) for n, v in d.items()}
  return cls(**kwargs)
