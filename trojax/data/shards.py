"""Shards on disk (schema v1) and the resumable runner that writes a dataset folder of them.

A shard is one `.npz` zip (deflate, entries dated 1980-01-01 so equal content gives equal bytes
apart from the header's creation info) with one entry per schema field plus `header`: UTF-8 JSON
bytes (uint8) holding
  format 'trojax-grasp-shard', schema_version, hand, hand_params, num_joints, rows, fields,
  sha256 {field: hex} (SHA-256 of each array: name, dtype, shape and C-order bytes),
  digest (SHA-256 over the per-field ones: the shard's content id), created {utc, host, trojax,
  python, numpy, unit when written by run_units}, info (whatever the writer passed).
Strings are stored at their minimal unicode width, so a digest depends on values only.
`write_shard` validates, then writes atomically (a hidden temporary in the same folder, fsync,
os.replace, fsync of the folder): a reader never sees half a shard. `read_shard` names the file,
the field (and row) of whatever is wrong: unreadable zip (truncation), an entry failing zip's
CRC or the SHA-256, a missing or extra field, an unknown schema version, bad values.

`run_units(out_dir, units)` is the generation driver: each unit (name, fn) is a deterministic
function returning the columns of one shard, or None (nothing to write; recorded so it is not
redone). `manifest.json` (atomic) lists every unit in order with its shard file, row count and
digest once done. A re-run skips finished units, deletes leftover temporaries (a unit killed
mid-write) and redoes unfinished units, so an interrupted-and-resumed run gives the same shards
and manifest as an uninterrupted one. A shard written but not yet in the manifest (killed between
the two renames) is simply redone. A different unit list or schema version in an existing folder
is an error. One writer per folder (no lock).
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import platform
import re
import zipfile
from pathlib import Path

import numpy as np

from trojax.data import schema
from trojax.errors import TrojaxError

SHARD_FORMAT = "trojax-grasp-shard"
MANIFEST_FORMAT = "trojax-grasp-dataset"
MANIFEST = "manifest.json"
HEADER_KEY = "header"
TMP_SUFFIX = ".tmp"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


# --------------------------------------------------------------------------- digests


def field_digest(name: str, a: np.ndarray) -> str:
  """SHA-256 of one column: its name, dtype, shape and C-order bytes."""
  a = np.ascontiguousarray(a)
  h = hashlib.sha256(f"{name}|{a.dtype.str}|{a.shape}|".encode())
  h.update(a.tobytes())
  return h.hexdigest()


def digest(columns) -> tuple[dict[str, str], str]:
  """({field: sha256}, overall sha256) of a shard's columns, in schema order."""
  per = {n: field_digest(n, columns[n]) for n in schema.NAMES}
  return per, hashlib.sha256(json.dumps([per[n] for n in schema.NAMES]).encode()).hexdigest()


def canonical(columns) -> dict[str, np.ndarray]:
  """Columns with strings at their minimal unicode width (digest then depends on values only)."""
  out = {}
  for n in schema.NAMES:
    a = np.asarray(columns[n]) if n in columns else None
    if a is not None and a.dtype.kind == "U":
      width = max(1, int(np.char.str_len(a).max())) if a.size else 1
      a = a.astype(f"<U{width}")
    out[n] = a
  out.update({k: v for k, v in columns.items() if k not in out})
  return {k: v for k, v in out.items() if v is not None}


# --------------------------------------------------------------------------- atomic files


def _fsync_dir(folder: Path) -> None:
  try:
    fd = os.open(folder, os.O_RDONLY)
  except OSError:  # some platforms cannot open folders
    return
  try:
    os.fsync(fd)
  finally:
    os.close(fd)


def tmp_path(path: Path) -> Path:
  """The temporary name `path` is written under (hidden, same folder, so os.replace is atomic)."""
  return path.with_name(f".{path.name}{TMP_SUFFIX}")


def atomic_write(path, write) -> None:
  """write(file object) into a temporary beside `path`, fsync, then rename over `path`."""
  path = Path(path)
  tmp = tmp_path(path)
  try:
    with open(tmp, "wb") as f:
      write(f)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except BaseException:
    tmp.unlink(missing_ok=True)
    raise
  _fsync_dir(path.parent)


def _write_npz(f, arrays: dict[str, np.ndarray]) -> None:
  with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED) as z:
    for key, a in arrays.items():
      info = zipfile.ZipInfo(key + ".npy", date_time=_ZIP_DATE)
      info.compress_type = zipfile.ZIP_DEFLATED
      with z.open(info, "w", force_zip64=True) as fid:
        np.lib.format.write_array(fid, np.asanyarray(a), allow_pickle=False)


# --------------------------------------------------------------------------- shards


def _creation() -> dict:
  from importlib import metadata

  try:
    version = metadata.version("trojax")
  except metadata.PackageNotFoundError:
    version = "unknown"
  return {"utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
          "host": platform.node(), "trojax": version, "python": platform.python_version(),
          "numpy": np.__version__}


def make_header(columns, hand, info=None, created=None) -> dict:
  per, overall = digest(columns)
  return {"format": SHARD_FORMAT, "schema_version": schema.SCHEMA_VERSION,
          "hand": str(columns["hand"][0]), "hand_params": str(columns["hand_params"][0]),
          "num_joints": int(hand.num_joints), "rows": int(len(columns["hand"])),
          "fields": list(schema.NAMES), "sha256": per, "digest": overall,
          "created": {**_creation(), **(created or {})}, "info": info or {}}


def write_shard(path, columns, header: dict | None = None) -> dict:
  """Validate `columns` (schema v1) and write them atomically as the shard `path` (.npz).

  `header`: extra JSON-able information, stored under the header's `info` (the required header
  keys are computed here). Returns the header written.
  """
  path = Path(path)
  if path.suffix != ".npz":
    raise TrojaxError(f"{path}: a shard file name must end in .npz")
  columns = canonical(columns)
  hand = schema.validate(columns, where=path)
  head = make_header(columns, hand, info=header)
  try:
    blob = json.dumps(head, sort_keys=True).encode()
  except TypeError as e:
    raise TrojaxError(f"{path}: header information is not JSON-able ({e})") from None
  arrays = {HEADER_KEY: np.frombuffer(blob, np.uint8), **{n: columns[n] for n in schema.NAMES}}
  atomic_write(path, lambda f: _write_npz(f, arrays))
  return head


def _read_header(path: Path, npz) -> dict:
  if HEADER_KEY + ".npy" not in npz.zip.namelist():
    raise TrojaxError(f"{path}: field 'header': missing; not a shard written by trojax.data")
  try:
    head = json.loads(bytes(npz[HEADER_KEY]).decode())
  except Exception as e:  # noqa: BLE001 - any decoding failure means a corrupt header
    raise TrojaxError(f"{path}: field 'header': unreadable ({type(e).__name__}: {e}); the file is "
                      f"corrupt") from None
  if not isinstance(head, dict) or head.get("format") != SHARD_FORMAT:
    raise TrojaxError(f"{path}: field 'header': format is not {SHARD_FORMAT!r}")
  if head.get("schema_version") != schema.SCHEMA_VERSION:
    raise TrojaxError(f"{path}: header field 'schema_version' is {head.get('schema_version')!r}; "
                      f"this trojax reads schema version {schema.SCHEMA_VERSION} only")
  if not isinstance(head.get("sha256"), dict):
    raise TrojaxError(f"{path}: header field 'sha256': missing")
  return head


def _read_field(path: Path, npz, name: str, head: dict) -> np.ndarray:
  if name + ".npy" not in npz.zip.namelist():
    raise TrojaxError(f"{path}: field {name!r}: missing (schema v{schema.SCHEMA_VERSION} requires it)")
  try:
    a = npz[name]
  except Exception as e:  # noqa: BLE001 - zip CRC, zlib or npy header errors
    raise TrojaxError(f"{path}: field {name!r}: unreadable, the file is corrupt (checksum: "
                      f"{type(e).__name__}: {e})") from None
  if field_digest(name, a) != head["sha256"].get(name):
    raise TrojaxError(f"{path}: field {name!r}: SHA-256 checksum mismatch; the shard was changed "
                      f"or corrupted after it was written")
  return a


def read_shard(path) -> tuple[dict[str, np.ndarray], dict]:
  """(columns, header) of a shard, validated (schema, checksums, values)."""
  path = Path(path)
  if not path.is_file():
    raise TrojaxError(f"{path}: no such shard file")
  try:
    npz = np.load(path, allow_pickle=False)
  except Exception as e:  # noqa: BLE001 - truncated or foreign files fail in many ways
    raise TrojaxError(f"{path}: not a readable shard (truncated or not an .npz written by "
                      f"trojax.data.write_shard): {type(e).__name__}: {e}") from None
  with npz:
    head = _read_header(path, npz)
    extra = sorted(set(k[:-4] for k in npz.zip.namelist()) - set(schema.NAMES) - {HEADER_KEY})
    if extra:
      raise TrojaxError(f"{path}: field {extra[0]!r}: not a schema v{schema.SCHEMA_VERSION} field")
    columns = {n: _read_field(path, npz, n, head) for n in schema.NAMES}
  hand = schema.validate(columns, where=path)
  rows = len(columns["hand"])
  expect = {"rows": rows, "hand": str(columns["hand"][0]), "num_joints": hand.num_joints,
            "hand_params": str(columns["hand_params"][0]), "digest": digest(columns)[1]}
  for key, value in expect.items():
    if head.get(key) != value:
      raise TrojaxError(f"{path}: header field {key!r} is {head.get(key)!r}, the arrays say {value!r}")
  return columns, head


# --------------------------------------------------------------------------- the runner


def _slug(name: str) -> str:
  return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._")[:64] or "unit"


def shard_name(index: int, unit: str) -> str:
  """The file a unit's shard gets: its position and a file-safe form of its name."""
  return f"{index:05d}-{_slug(unit)}.npz"


def _check_units(units) -> list[str]:
  names = []
  for u in units:
    if not (isinstance(u, tuple) and len(u) == 2 and isinstance(u[0], str) and u[0] and callable(u[1])):
      raise TrojaxError(f"run_units: each unit must be a (non-empty name, function) pair, got {u!r}")
    names.append(u[0])
  dup = sorted({n for n in names if names.count(n) > 1})
  if dup:
    raise TrojaxError(f"run_units: unit names must be unique; repeated: {dup[:5]}")
  return names


def read_manifest(out_dir) -> dict:
  """A dataset folder's manifest, checked for format and schema version."""
  path = Path(out_dir) / MANIFEST
  try:
    m = json.loads(path.read_text())
  except (OSError, json.JSONDecodeError) as e:
    raise TrojaxError(f"{path}: unreadable manifest ({type(e).__name__}: {e})") from None
  if not isinstance(m, dict) or m.get("format") != MANIFEST_FORMAT or not isinstance(m.get("units"), list):
    raise TrojaxError(f"{path}: not a trojax dataset manifest (format {MANIFEST_FORMAT!r})")
  if m.get("schema_version") != schema.SCHEMA_VERSION:
    raise TrojaxError(f"{path}: field 'schema_version' is {m.get('schema_version')!r}; this trojax "
                      f"writes and reads schema version {schema.SCHEMA_VERSION}")
  return m


def _write_manifest(out_dir: Path, manifest: dict) -> None:
  blob = (json.dumps(manifest, indent=1) + "\n").encode()
  atomic_write(out_dir / MANIFEST, lambda f: f.write(blob))


def _open_manifest(out_dir: Path, names: list[str]) -> dict:
  if not (out_dir / MANIFEST).exists():
    return {"format": MANIFEST_FORMAT, "schema_version": schema.SCHEMA_VERSION,
            "units": [{"name": n, "done": False, "shard": None, "rows": None, "digest": None}
                      for n in names]}
  m = read_manifest(out_dir)
  old = [u.get("name") for u in m["units"]]
  if old != names:
    k = next((i for i, (a, b) in enumerate(zip(old, names)) if a != b), min(len(old), len(names)))
    raise TrojaxError(
        f"{out_dir / MANIFEST}: this folder was generated with a different unit list ({len(old)} "
        f"units, now {len(names)}; first difference at unit {k}: "
        f"{old[k] if k < len(old) else None!r} -> {names[k] if k < len(names) else None!r}); "
        f"use a new folder or the same units")
  return m


def _clean_temporaries(out_dir: Path) -> None:
  for p in out_dir.glob(f".*{TMP_SUFFIX}"):
    p.unlink(missing_ok=True)


def run_units(out_dir, units, progress: bool = True) -> dict:
  """Run the units not yet finished in `out_dir`, one shard each; returns the manifest.

  units: [(unit_name, fn)], fn() -> shard columns (schema v1) or None, or a tuple (columns or
  None, info dict) whose info is stored in the unit's manifest entry. See the module docstring
  for resumption; an exception in a unit propagates after the finished units are recorded.
  """
  from tqdm import tqdm

  names = _check_units(units)
  out_dir = Path(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)
  manifest = _open_manifest(out_dir, names)
  _clean_temporaries(out_dir)
  if not (out_dir / MANIFEST).exists():
    _write_manifest(out_dir, manifest)
  done = sum(u["done"] for u in manifest["units"])
  with tqdm(total=len(units), initial=done, desc=f"units -> {out_dir.name}", unit="unit",
            disable=not progress) as bar:
    for i, ((name, fn), entry) in enumerate(zip(units, manifest["units"])):
      if entry["done"]:
        continue
      result = fn()
      # fn may return (columns or None, info): a JSON-able, deterministic dict (e.g. per-stage
      # counts) kept in the manifest entry, so a resumed run's summary still knows it.
      columns, info = result if isinstance(result, tuple) else (result, None)
      if columns is None:
        entry.update(done=True, shard=None, rows=0, digest=None)
      else:
        shard = shard_name(i, name)
        head = write_shard(out_dir / shard, columns, {"unit": name})
        entry.update(done=True, shard=shard, rows=head["rows"], digest=head["digest"])
      if info is not None:
        entry["info"] = info
      _write_manifest(out_dir, manifest)
      bar.update(1)
  return manifest
