"""Checkpoints: numpy .npz of every array plus a JSON manifest, written atomically.

Layout: OUT/checkpoints/step_000001000/{arrays.npz, meta.json}. `arrays.npz` holds the training
state by tree path ('params/denoiser/layers/scene/q/w', 'opt/mu/...', 'step', 'key', ...);
`meta.json` the format version, step, training and model configs (full, so a checkpoint loads
whatever the presets say later), the data position, the shape and dtype of every array and the
SHA-256 of arrays.npz. A checkpoint is written under a temporary name and renamed into place
(rename is atomic on POSIX), so a crash leaves either the old set or the new one; the last
`keep` are kept. Reading checks the checksum, the manifest and every array against the
expected tree, and any mismatch is a TrojaxError naming the file.

`load_checkpoint(path)` (re-exported as `trojax.load_checkpoint`) takes a run folder, its
`checkpoints/` folder (the latest), one checkpoint or a shipped model's name (trojax.weights:
"10M") and returns the `Params` that
`trojax.sample` takes. `export` writes a parameters-only checkpoint in bfloat16 (stored as uint16
bit patterns, since .npz has no bfloat16), float32, or int8: every matrix as int8 with one float32
scale per output column of each stacked layer (symmetric, round to nearest; `scale/<name>` beside
it), vectors in bfloat16. All load back as float32. int8 is what lets the 10M preset ship: its
11.2M parameters are 22 MB in bfloat16, over the 16-MB limit, and 11.5 MB in int8.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from trojax import weights
from trojax.errors import TrojaxError
from trojax.model.params import Params, shapes
from trojax.model.presets import ModelConfig

FORMAT, VERSION = "trojax-checkpoint", 1
ARRAYS, META = "arrays.npz", "meta.json"
_STEP_DIR = re.compile(r"^step_(\d+)$")


# Trees <-> named arrays -----------------------------------------------------------------------

def _part(k) -> str:
  for attr in ("key", "name", "idx"):
    if hasattr(k, attr):
      return str(getattr(k, attr))
  return str(k)


def flatten(tree) -> dict[str, np.ndarray]:
  leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
  return {"/".join(_part(k) for k in path): np.asarray(x) for path, x in leaves}


def unflatten(template, arrays: dict[str, np.ndarray], where: str, *, prefix: str = ""):
  """Fill `template`'s leaves (arrays or ShapeDtypeStructs) from `arrays[prefix + name]`,
  checking names, shapes and dtypes."""
  leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
  out, expected = [], set()
  for path, leaf in leaves:
    name = prefix + "/".join(_part(k) for k in path)
    expected.add(name)
    if name not in arrays:
      raise TrojaxError(f"checkpoint {where}: array {name!r} is missing (written for another "
                        f"model or stage?)")
    a = arrays[name]
    if tuple(a.shape) != tuple(leaf.shape) or np.dtype(a.dtype) != np.dtype(leaf.dtype):
      raise TrojaxError(f"checkpoint {where}: array {name!r} is {a.dtype}{list(a.shape)}, expected "
                        f"{np.dtype(leaf.dtype)}{list(leaf.shape)} (model config mismatch?)")
    out.append(a)
  extra = sorted(n for n in arrays if n.startswith(prefix) and n not in expected)
  if extra:
    raise TrojaxError(f"checkpoint {where}: unexpected arrays {extra[:5]} (written for another "
                      f"model or stage?)")
  return jax.tree_util.tree_unflatten(treedef, out)


def _encode(a: np.ndarray) -> np.ndarray:
  return a.view(np.uint16) if a.dtype.name == "bfloat16" else a


def _decode(a: np.ndarray, dtype: str) -> np.ndarray:
  if dtype == "bfloat16":
    import ml_dtypes
    return a.view(ml_dtypes.bfloat16)
  return a


# Writing --------------------------------------------------------------------------------------

def _fsync_dir(path: Path) -> None:
  try:
    fd = os.open(path, os.O_RDONLY)
  except OSError:
    return
  try:
    os.fsync(fd)
  except OSError:
    pass
  finally:
    os.close(fd)


def _write(path: Path, write) -> None:
  with open(path, "wb") as f:
    write(f)
    f.flush()
    os.fsync(f.fileno())


def save(directory, arrays: dict[str, np.ndarray], meta: dict, *, keep: int) -> Path:
  """Writes checkpoint `step_{meta['step']:09d}` in `directory` atomically; prunes to `keep`."""
  directory = Path(directory)
  directory.mkdir(parents=True, exist_ok=True)
  name = f"step_{int(meta['step']):09d}"
  tmp = directory / f".tmp-{name}-{os.getpid()}"
  shutil.rmtree(tmp, ignore_errors=True)
  tmp.mkdir()
  encoded = {k: _encode(v) for k, v in arrays.items()}
  _write(tmp / ARRAYS, lambda f: np.savez(f, **encoded))
  digest = hashlib.sha256((tmp / ARRAYS).read_bytes()).hexdigest()
  meta = {"format": FORMAT, "version": VERSION, **meta, "sha256": digest,
          "arrays": {k: [list(v.shape), v.dtype.name] for k, v in arrays.items()}}
  _write(tmp / META, lambda f: f.write(json.dumps(meta, indent=1).encode()))
  final = directory / name
  if final.exists():  # the same step again (a finished run resumed): swap, then drop the old one
    old = directory / f".old-{name}-{os.getpid()}"
    os.rename(final, old)
    os.rename(tmp, final)
    shutil.rmtree(old, ignore_errors=True)
  else:
    os.rename(tmp, final)
  _fsync_dir(directory)
  prune(directory, keep)
  return final


def checkpoints(directory) -> list[Path]:
  """Complete checkpoints in `directory`, oldest first."""
  directory = Path(directory)
  if not directory.is_dir():
    return []
  found = [(int(m.group(1)), p) for p in directory.iterdir()
           if (m := _STEP_DIR.match(p.name)) and (p / META).exists()]
  return [p for _, p in sorted(found)]


def prune(directory, keep: int) -> None:
  for p in checkpoints(directory)[:-keep]:
    shutil.rmtree(p, ignore_errors=True)
  for p in Path(directory).glob(".tmp-*"):  # left by a crash in an earlier run
    if not p.name.endswith(f"-{os.getpid()}"):
      shutil.rmtree(p, ignore_errors=True)


def latest(directory) -> Path | None:
  found = checkpoints(directory)
  return found[-1] if found else None


# Reading --------------------------------------------------------------------------------------

def resolve(path) -> Path:
  """A run folder, a checkpoints folder (-> latest), one checkpoint, or the name of a model
  trojax ships (trojax.weights, e.g. "10M"; a folder of that name wins) -> that checkpoint."""
  if not Path(path).exists() and (shipped := weights.path(str(path))) is not None:
    path = shipped
  path = Path(path)
  if (path / META).exists():
    return path
  for d in (path, path / "checkpoints"):
    if (found := latest(d)) is not None:
      return found
  if not path.exists():
    raise TrojaxError(f"checkpoint {path}: no such file or folder (and not a shipped model's name: "
                      f"{', '.join(weights.SHIPPED)})")
  raise TrojaxError(f"checkpoint {path}: neither a checkpoint (no {META}) nor a folder of them "
                    f"(no step_* checkpoint in it or in its checkpoints/)")


def read(path) -> tuple[Path, dict, dict[str, np.ndarray]]:
  """-> (checkpoint folder, manifest, arrays), everything verified."""
  ckpt = resolve(path)
  try:
    meta = json.loads((ckpt / META).read_text())
  except (OSError, ValueError) as e:
    raise TrojaxError(f"checkpoint {ckpt / META}: unreadable ({e}); the checkpoint is corrupted") from None
  if not isinstance(meta, dict) or meta.get("format") != FORMAT:
    raise TrojaxError(f"checkpoint {ckpt / META}: not a trojax checkpoint manifest")
  if meta.get("version") != VERSION:
    raise TrojaxError(f"checkpoint {ckpt}: format version {meta.get('version')}, this trojax reads {VERSION}")
  try:
    blob = (ckpt / ARRAYS).read_bytes()
  except OSError as e:
    raise TrojaxError(f"checkpoint {ckpt / ARRAYS}: unreadable ({e})") from None
  if hashlib.sha256(blob).hexdigest() != meta.get("sha256"):
    raise TrojaxError(f"checkpoint {ckpt / ARRAYS}: checksum mismatch, the file is corrupted or "
                      f"truncated; delete {ckpt} to fall back to the previous checkpoint")
  try:
    with np.load(ckpt / ARRAYS, allow_pickle=False) as z:
      raw = {k: z[k] for k in z.files}
  except Exception as e:  # zipfile / format errors despite a matching checksum
    raise TrojaxError(f"checkpoint {ckpt / ARRAYS}: unreadable ({e})") from None
  listed = meta.get("arrays", {})
  if set(listed) != set(raw):
    raise TrojaxError(f"checkpoint {ckpt}: arrays.npz and meta.json list different arrays")
  arrays = {k: _decode(v, listed[k][1]) for k, v in raw.items()}
  return ckpt, meta, arrays


def model_config(meta: dict, where) -> ModelConfig:
  from trojax.train.config import from_dict

  if "model_config" not in meta:
    raise TrojaxError(f"checkpoint {where}: manifest has no model_config")
  return from_dict(ModelConfig, meta["model_config"])


def params_from(meta: dict, arrays: dict, where, *, config: ModelConfig | None = None) -> Params:
  """The float32 Params stored in a checkpoint (training or exported). `config` (default: the
  checkpoint's own) must have the same parameter shapes; it may differ in static settings such
  as the matmul dtype."""
  cfg = model_config(meta, where) if config is None else config
  f32 = {k: _dequantized(k, v, arrays, where) for k, v in arrays.items() if not k.startswith(_SCALE)}
  params = unflatten(shapes(cfg), f32, str(where), prefix="params/")
  return jax.tree.map(jnp.asarray, params)


_SCALE = "scale/"  # int8 exports: `scale/<name>` holds the float32 column scales of int8 `<name>`
EXPORT_DTYPES = ("bfloat16", "float32", "int8")


def _dequantized(name: str, a: np.ndarray, arrays: dict, where) -> np.ndarray:
  if not name.startswith("params/"):
    return a
  if a.dtype == np.int8:
    if _SCALE + name not in arrays:
      raise TrojaxError(f"checkpoint {where}: int8 array {name!r} has no {_SCALE + name!r} beside it")
    return a.astype(np.float32) * arrays[_SCALE + name]
  return a.astype(np.float32) if a.dtype.name == "bfloat16" else a


def quantize_int8(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """(..., in, out) float matrix -> (int8 of its shape, float32 scale (..., 1, out)): per output
  column (of each stacked layer), scale = max|w| / 127, so every weight is off by at most half a
  scale step."""
  w = np.asarray(w, np.float32)
  peak = np.abs(w).max(axis=-2, keepdims=True)
  scale = np.where(peak > 0, peak / 127.0, 1.0).astype(np.float32)
  return np.clip(np.rint(w / scale), -127, 127).astype(np.int8), scale


def _cast(name: str, a: np.ndarray, dtype: str) -> dict[str, np.ndarray]:
  import ml_dtypes

  if not (a.dtype.kind == "f" or a.dtype.name == "bfloat16"):
    return {name: a}
  if dtype == "int8" and a.ndim >= 2:
    q, scale = quantize_int8(a)
    return {name: q, _SCALE + name: scale}
  cast = np.float32 if dtype == "float32" else ml_dtypes.bfloat16
  return {name: np.asarray(a).astype(cast)}


def load_checkpoint(path) -> Params:
  """A run folder, its checkpoints/ folder (the latest), one checkpoint or a shipped model's
  name ("10M", trojax.weights) -> `Params` for `trojax.sample`."""
  ckpt, meta, arrays = read(path)
  return params_from(meta, arrays, ckpt)


def export(path, out, *, dtype: str = "bfloat16") -> Path:
  """A parameters-only copy of a checkpoint (no optimiser state; cannot resume), in `dtype`
  ('bfloat16', 'float32' or 'int8', module docstring). -> the written checkpoint folder `out/step_N`."""
  if dtype not in EXPORT_DTYPES:
    raise TrojaxError(f"export dtype: expected one of {EXPORT_DTYPES}, got {dtype!r}")
  ckpt, meta, arrays = read(path)
  params = {}
  for k, v in arrays.items():
    if k.startswith("params/"):
      params.update(_cast(k, _dequantized(k, v, arrays, ckpt), dtype))
  keep = ("step", "stage", "model_config", "train_config")
  return save(out, params, {**{k: meta[k] for k in keep if k in meta}, "kind": "params",
                            "exported_from": str(ckpt)}, keep=1 << 30)
