"""`trojax.data.load`: a shard or a dataset folder as a sequence of grasp annotations.

`load(path)` reads one shard file or a folder of them (through its manifest.json when there is
one, else every `*.npz` but the cloud caches; a folder of such folders is their union),
validating each (schema, checksums, values, trojax.data.shards) and the manifest (every unit
finished, digests as recorded); an unfinished folder is an error unless `partial=True`. Errors
name the file, the field and the row.

`Dataset` is a `collections.abc.Sequence` of `Annotation`s (frozen; the schema's fields as
attributes, `T_world_root`, `q`, `D_avg`, ..., plus `shard` and `row`, where it came from).
Indexing with an int gives an Annotation; a slice, an index array or `select` give a Dataset view
(no copy of the shards). `columns` stacks every field over the view; `q` is NaN-padded to the
widest hand's joint count because shards of different hands differ in J (`by_hand()` gives
one view per hand). `split` holds out target objects (explicit ids, or a stable SHA-256 rule),
so evaluation sees objects training never did. `batches(...)` is the training source
(trojax.data.source).

Point clouds are rebuilt, never stored in a shard: `Annotation.scene()` is `Scene.make` of the
target, its pose, `EnvSpec(scene_type, dims)`, the obstacles and `cloud_seed` (deterministic:
trimesh's seeded area-weighted sampling). `Dataset.clouds(i)` returns the float32 clouds from a
store keyed by the whole recipe (ids, poses, environment, seed; not by `scene_id`, which only
labels clutter groups), so rows of one scene share one rebuild. The store keeps the most recent
CLOUD_CACHE_SIZE rebuilds in memory and reads `<shard>.clouds.npz` cache files beside the shards,
which `Dataset.cache_clouds()` writes (atomically; tied to the shard's digest, so a stale cache
is ignored). Training from a large dataset should run `cache_clouds()` once first.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from trojax.data import schema, shards
from trojax.errors import TrojaxError

CLOUD_CACHE_SIZE = 4096  # rebuilt scenes kept in memory (~30 kB each)
CLOUD_SUFFIX = ".clouds.npz"
SPLIT_SALT = "trojax-split-v1"


@dataclasses.dataclass(frozen=True, eq=False)
class Annotation:
  """One grasp annotation (schema v1, trojax.data.schema) and where it is stored."""

  hand: str
  hand_params: str
  grasp_type: int
  target_id: str
  T_world_object: np.ndarray  # (4,4)
  scene_type: str
  scene_dims: np.ndarray  # (4,) zero-padded
  num_obstacles: int
  obstacle_ids: tuple[str, ...]  # (25,) '' padded
  T_world_obstacles: np.ndarray  # (25,4,4) identity padded
  T_world_root: np.ndarray  # (4,4)
  q: np.ndarray  # (J,) float32
  D_obj: float
  D_env_prox: float
  D_env_enc: float
  D_env: float
  D_avg: float
  cloud_seed: int
  scene_id: int
  shard: str  # the shard file
  row: int  # the row in that shard

  @property
  def obstacles(self) -> tuple[tuple[str, np.ndarray], ...]:
    """(id, T_world_obstacle) of the obstacles in use."""
    n = self.num_obstacles
    return tuple(zip(self.obstacle_ids[:n], self.T_world_obstacles[:n]))

  @property
  def env(self):
    """The trojax.scene.EnvSpec of the row's environment."""
    from trojax.scene.scene import EnvSpec

    n = schema.SCENE_DIMS[self.scene_type]
    return EnvSpec(self.scene_type, tuple(float(d) for d in self.scene_dims[:n]))

  def hand_model(self):
    """The HandModel of the row (derived hands included)."""
    return schema.hand_model(self.hand, self.hand_params)

  def scene(self, seed: int | None = None):
    """The trojax.Scene of the row, clouds rebuilt with `seed` (default: the stored cloud_seed)."""
    from trojax.data.objects import scene_object
    from trojax.scene.scene import Scene

    return Scene.make(scene_object(self.target_id), self.T_world_object, env=self.env,
                      obstacles=[(scene_object(o), T) for o, T in self.obstacles],
                      seed=self.cloud_seed if seed is None else int(seed))

  def cloud_key(self) -> str:
    """The clouds' recipe id (equal exactly when Scene.make would get equal inputs)."""
    n = self.num_obstacles
    recipe = (self.target_id, self.scene_type, self.obstacle_ids[:n], self.cloud_seed)
    h = hashlib.sha256(repr(recipe).encode())
    for a in (self.T_world_object, self.scene_dims, self.T_world_obstacles[:n]):
      h.update(np.ascontiguousarray(a, np.float64).tobytes())
    return h.hexdigest()[:40]


assert tuple(f.name for f in dataclasses.fields(Annotation))[:len(schema.NAMES)] == schema.NAMES


@dataclasses.dataclass(frozen=True)
class _Part:
  path: Path
  header: dict
  columns: dict


class _CloudStore:
  """Recipe key -> (object_points (512,3), env_points (2048,3)) float32; cache files + an LRU."""

  def __init__(self, size: int = CLOUD_CACHE_SIZE):
    self.size, self.files, self.recent = size, {}, collections.OrderedDict()
    self.lock = threading.Lock()

  def read_file(self, path: Path, shard_digest: str) -> bool:
    """Take in a cache file if it belongs to the shard with `shard_digest`."""
    try:
      with np.load(path, allow_pickle=False) as z:
        if str(z["shard_digest"]) != shard_digest:
          return False
        keys, obj, env = z["keys"], z["object_points"], z["env_points"]
    except Exception:  # noqa: BLE001 - an unreadable cache is rebuilt, never trusted
      return False
    with self.lock:
      self.files.update({str(k): (obj[u], env[u]) for u, k in enumerate(keys)})
    return True

  def get(self, key: str, build):
    with self.lock:
      hit = self.files.get(key) or self.recent.get(key)
      if hit is not None:
        if key in self.recent:
          self.recent.move_to_end(key)
        return hit
    scene = build()
    clouds = (np.asarray(scene.object_points, np.float32), np.asarray(scene.env_points, np.float32))
    with self.lock:
      self.recent[key] = clouds
      while len(self.recent) > self.size:
        self.recent.popitem(last=False)
    return clouds


class _Table:
  """The loaded shards, concatenated once; views index into it."""

  def __init__(self, parts: list[_Part]):
    self.parts = tuple(parts)
    self.store = _CloudStore()
    cols = [p.columns for p in parts]
    self.width = max([c["q"].shape[1] for c in cols], default=0)
    self.columns = {}
    for n in schema.NAMES:
      if n == "q":
        self.columns[n] = np.concatenate([np.pad(c["q"], ((0, 0), (0, self.width - c["q"].shape[1])),
                                                 constant_values=np.nan) for c in cols]) \
            if cols else np.zeros((0, 0), np.float32)
      elif cols:
        self.columns[n] = np.concatenate([c[n] for c in cols])
      else:
        self.columns[n] = np.zeros((0,) + tuple(s for s in schema.FIELD[n].shape if s != "J"))
    self.part = np.concatenate([np.full(len(c["hand"]), k, np.int32) for k, c in enumerate(cols)]) \
        if cols else np.zeros(0, np.int32)
    self.row = np.concatenate([np.arange(len(c["hand"])) for c in cols]) if cols else np.zeros(0, np.int64)
    self.keys: dict[int, str] = {}

  def annotation(self, g: int) -> Annotation:
    c, k = self.columns, int(self.part[g])
    J = self.parts[k].columns["q"].shape[1]
    values = {}
    for f in schema.FIELDS:
      v = c[f.name][g]
      if f.name == "q":
        v = v[:J].copy()
      elif f.name == "obstacle_ids":
        v = tuple(str(s) for s in v)
      elif f.shape:
        v = v.copy()
      elif f.dtype == "str":
        v = str(v)
      elif f.dtype.startswith("int"):
        v = int(v)
      else:
        v = float(v)
      values[f.name] = v
    return Annotation(**values, shard=str(self.parts[k].path), row=int(self.row[g]))

  def cloud_key(self, g: int) -> str:
    if g not in self.keys:
      self.keys[g] = self.annotation(g).cloud_key()
    return self.keys[g]

  def clouds(self, g: int):
    return self.store.get(self.cloud_key(g), lambda: self.annotation(g).scene())


class Dataset(Sequence):
  """A view of loaded shards: a Sequence of Annotation (module docstring)."""

  def __init__(self, table: _Table, index: np.ndarray | None = None):
    self._table = table
    self._index = np.arange(len(table.part), dtype=np.int64) if index is None else \
        np.asarray(index, np.int64)

  def __len__(self) -> int:
    return len(self._index)

  def __getitem__(self, i):
    if isinstance(i, (int, np.integer)):
      if not -len(self) <= i < len(self):
        raise IndexError(f"dataset index {i} out of range for {len(self)} annotations")
      return self._table.annotation(int(self._index[i]))
    if isinstance(i, slice):
      return Dataset(self._table, self._index[i])
    return self.select(i)

  def __repr__(self) -> str:
    return f"Dataset({len(self)} annotations, {len(self.hands)} hands, {len(self.objects)} objects)"

  def select(self, indices) -> "Dataset":
    """The view of rows `indices` (ints or a boolean mask over this view)."""
    indices = np.asarray(indices)
    if indices.dtype == bool:
      if indices.shape != (len(self),):
        raise TrojaxError(f"Dataset.select: mask shape {indices.shape}, expected ({len(self)},)")
      indices = np.flatnonzero(indices)
    if indices.size and (indices.min() < -len(self) or indices.max() >= len(self)):
      raise TrojaxError(f"Dataset.select: indices out of range for {len(self)} annotations")
    return Dataset(self._table, self._index[indices.astype(np.int64)])

  @property
  def columns(self) -> dict[str, np.ndarray]:
    """Every schema field stacked over the view; `q` (N, max J) NaN-padded past each hand's J."""
    return {n: a[self._index] for n, a in self._table.columns.items()}

  @property
  def shards(self) -> tuple[str, ...]:
    return tuple(str(p.path) for p in self._table.parts)

  @property
  def hands(self) -> tuple[tuple[str, str], ...]:
    """The distinct (hand, hand_params) of the view, sorted."""
    c = self._table.columns
    return tuple(sorted(set(zip(c["hand"][self._index].tolist(), c["hand_params"][self._index].tolist()))))

  @property
  def objects(self) -> tuple[str, ...]:
    """The distinct target ids of the view, sorted."""
    return tuple(sorted(set(self._table.columns["target_id"][self._index].tolist())))

  def by_hand(self) -> dict[tuple[str, str], "Dataset"]:
    """One view per (hand, hand_params)."""
    c = self._table.columns
    h, p = c["hand"][self._index], c["hand_params"][self._index]
    return {k: self.select((h == k[0]) & (p == k[1])) for k in self.hands}

  def split(self, held_out_objects=None, *, fraction: float = 0.1, salt: str = SPLIT_SALT):
    """(train, held_out) views by target object id.

    `held_out_objects`: ids to hold out; None holds out every id whose SHA-256(salt + id), read
    as a number in [0, 1), is below `fraction` (stable across machines and dataset sizes: adding
    objects never moves an old one between the splits).
    """
    if held_out_objects is None:
      if not 0 <= fraction <= 1:
        raise TrojaxError(f"Dataset.split: fraction must be in [0, 1], got {fraction!r}")
      held = {o for o in self.objects if held_out_hash(o, salt) < fraction}
    else:
      held = {held_out_objects} if isinstance(held_out_objects, str) else set(held_out_objects)
    mask = np.isin(self._table.columns["target_id"][self._index], sorted(held))
    return self.select(~mask), self.select(mask)

  def scene(self, i: int, seed: int | None = None):
    """The trojax.Scene of annotation i (geometry and clouds rebuilt)."""
    return self[i].scene(seed)

  def clouds(self, i: int) -> tuple[np.ndarray, np.ndarray]:
    """(object_points (512,3), env_points (2048,3)) float32 of annotation i, from the store."""
    return self._table.clouds(int(self._index[i]))

  def cache_clouds(self, progress: bool = True) -> list[str]:
    """Write `<shard>.clouds.npz` beside every shard of the view (all its rows); the paths."""
    from tqdm import tqdm

    t, out = self._table, []
    for k in tqdm(sorted(set(t.part[self._index].tolist())), desc="cloud caches", disable=not progress):
      part = t.parts[k]
      rows = np.flatnonzero(t.part == k)
      keys = {}
      for g in rows:
        keys.setdefault(t.cloud_key(int(g)), int(g))
      clouds = [t.clouds(g) for g in keys.values()]
      arrays = {"keys": np.array(list(keys), dtype=str),
                "object_points": np.stack([c[0] for c in clouds]),
                "env_points": np.stack([c[1] for c in clouds]),
                "shard_digest": np.array(part.header["digest"])}
      path = cloud_cache_path(part.path)
      shards.atomic_write(path, lambda f, a=arrays: np.savez(f, **a))
      out.append(str(path))
    return out

  def fingerprint(self) -> str:
    """SHA-256 of the shards' digests and this view's rows: a position is tied to it."""
    h = hashlib.sha256(repr([p.header["digest"] for p in self._table.parts]).encode())
    h.update(self._index.tobytes())
    return h.hexdigest()

  def batches(self, *, global_batch: int, process_index: int = 0, process_count: int = 1,
              seed: int = 0):
    """The training BatchSource over this view (trojax.data.source.DatasetSource)."""
    from trojax.data.source import DatasetSource

    return DatasetSource(self, global_batch=global_batch, process_index=process_index,
                         process_count=process_count, seed=seed)


def held_out_hash(object_id: str, salt: str = SPLIT_SALT) -> float:
  """SHA-256(salt + id) as a number in [0, 1)."""
  return int(hashlib.sha256((salt + object_id).encode()).hexdigest()[:16], 16) / 2.0**64


def cloud_cache_path(shard_path) -> Path:
  """The cloud cache file beside a shard: a.npz -> a.clouds.npz."""
  p = Path(shard_path)
  return p.with_name(p.name.removesuffix(".npz") + CLOUD_SUFFIX)


def _folder_shards(folder: Path, partial: bool) -> tuple[list[Path], dict[Path, str]]:
  """The shard files of a folder, and the digests its manifest records. A folder with neither
  manifest nor shards of its own but dataset folders inside (what `generate --workers` writes:
  one per hand) is their union, in name order."""
  if not (folder / shards.MANIFEST).exists():
    files = sorted(p for p in folder.glob("*.npz") if not p.name.endswith(CLOUD_SUFFIX))
    subs = sorted(p for p in folder.iterdir() if (p / shards.MANIFEST).is_file())
    if not files and subs:
      files, recorded = [], {}
      for sub in subs:
        f, r = _folder_shards(sub, partial)
        files += f
        recorded.update(r)
      return files, recorded
    if not files:
      raise TrojaxError(f"{folder}: no manifest.json, no .npz shards and no dataset folders inside; "
                        f"not a trojax dataset folder")
    return files, {}
  m = shards.read_manifest(folder)
  pending = [u["name"] for u in m["units"] if not u.get("done")]
  if pending and not partial:
    raise TrojaxError(f"{folder}: dataset unfinished, {len(pending)} of {len(m['units'])} units "
                      f"pending (first {pending[0]!r}); resume its generation, or load(..., "
                      f"partial=True) for the finished part")
  done = [u for u in m["units"] if u.get("done") and u.get("shard")]
  files = [folder / u["shard"] for u in done]
  for f in files:
    if not f.is_file():
      raise TrojaxError(f"{folder / shards.MANIFEST}: lists shard {f.name!r}, which is missing")
  return files, {folder / u["shard"]: u["digest"] for u in done}


def load(path, *, partial: bool = False) -> Dataset:
  """A shard file or a dataset folder, validated, as a Dataset (module docstring)."""
  from tqdm import tqdm

  path = Path(path)
  if not path.exists():
    raise TrojaxError(f"{path}: no such dataset file or folder")
  files, recorded = _folder_shards(path, partial) if path.is_dir() else ([path], {})
  parts = []
  for f in tqdm(files, desc="loading shards", disable=len(files) < 16):
    columns, header = shards.read_shard(f)
    if f in recorded and recorded[f] != header["digest"]:
      raise TrojaxError(f"{f}: content digest differs from the one manifest.json recorded; the "
                        f"shard was replaced after generation")
    parts.append(_Part(f, header, columns))
  table = _Table(parts)
  for part in parts:
    cache = cloud_cache_path(part.path)
    if cache.is_file():
      table.store.read_file(cache, part.header["digest"])
  return Dataset(table)
