"""The grasp dataset's schema (version 1): one row per annotation, its field table and validation.

`FIELDS` is the single source of truth: every writer, reader and test takes names, dtypes and
per-row shapes from it. A shard holds N rows of ONE hand (J = that hand's num_joints). Point clouds
are not stored: `Scene.make` rebuilds them from the object ids, poses, environment and
`cloud_seed` (trojax.data.dataset), so a row is ~1 kB before compression.

Conventions of this version (decisions, so that every generation stage writes the same thing):
  * strings are numpy unicode ('<U..', any width); writers need not pad them;
  * `scene_dims` holds EnvSpec dims zero-padded to 4: table (side x, side y), shelf (depth, width,
    height, thickness), box (inner x, inner y, wall height, wall thickness); the scene types are
    'table', 'shelf' and 'box' (every row has an environment, so `env_points` always exists);
  * obstacles are padded to MAX_OBSTACLES: ids '' and poses identity past `num_obstacles`;
  * `hand_params` is '' for a named hand, else a JSON object of `trojax.hand.derive.derive_hand`
    keyword arguments (s_link, s_joint, seed, range_mode) applied to the named hand's
    description (`hand_model` below builds it; the palm frame is the original hand's);
  * `q` must lie within the hand's joint limits plus Q_TOLERANCE (rad or m): a writer clips the
    small overshoot a soft-limit simulator leaves;
  * the difficulty terms are in [0, 1]; `grasp_type` is 0 (power) or 1 (precision);
  * `cloud_seed` is a non-negative int64 (Scene.make's seed); `scene_id` groups rows that share
    one cluttered scene (a label: clouds are cached by the full recipe, not by scene_id).
`validate` names the file (`where`), the field and the first bad row in its TrojaxError.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Mapping

import numpy as np

from trojax.errors import TrojaxError

SCHEMA_VERSION = 1
MAX_OBSTACLES = 25
SCENE_TYPES = ("table", "shelf", "box")
SCENE_DIMS = {"table": 2, "shelf": 4, "box": 4}  # how many of the 4 scene_dims are used
GRASP_TYPES = ("power", "precision")
DIFFICULTY = ("D_obj", "D_env_prox", "D_env_enc", "D_env", "D_avg")
DERIVE_KEYS = ("s_link", "s_joint", "seed", "range_mode")
Q_TOLERANCE = 1e-3  # rad (or m): how far q may pass a joint limit
RIGID_TOLERANCE = 1e-5  # max |R R^T - I|, and |last row - (0 0 0 1)|


@dataclasses.dataclass(frozen=True)
class Field:
  name: str
  dtype: str  # numpy dtype name; 'str' = unicode of any width
  shape: tuple  # per row; 'J' is the hand's num_joints
  meaning: str


FIELDS = (
    Field("hand", "str", (), "hand name for trojax.load_hand ('procedural:3', 'allegro_right'); "
          "the same in every row of a shard"),
    Field("hand_params", "str", (), "'' or JSON of derive_hand arguments (derived hands)"),
    Field("grasp_type", "int8", (), "0 power, 1 precision"),
    Field("target_id", "str", (), "the grasped object's id (trojax.data.objects)"),
    Field("T_world_object", "float64", (4, 4), "target object pose"),
    Field("scene_type", "str", (), "'table' | 'shelf' | 'box' (trojax.scene.EnvSpec kind)"),
    Field("scene_dims", "float64", (4,), "EnvSpec dims, zero-padded to 4"),
    Field("num_obstacles", "int16", (), "obstacles in use, 0..MAX_OBSTACLES"),
    Field("obstacle_ids", "str", (MAX_OBSTACLES,), "obstacle object ids, '' past num_obstacles"),
    Field("T_world_obstacles", "float64", (MAX_OBSTACLES, 4, 4),
          "obstacle poses, identity past num_obstacles"),
    Field("T_world_root", "float64", (4, 4), "wrist (root link) pose of the grasp"),
    Field("q", "float32", ("J",), "joint values in the hand's joint_names order"),
    Field("D_obj", "float32", (), "object difficulty, [0, 1]"),
    Field("D_env_prox", "float32", (), "environment proximity difficulty, [0, 1]"),
    Field("D_env_enc", "float32", (), "environment enclosure difficulty, [0, 1]"),
    Field("D_env", "float32", (), "environment difficulty, [0, 1]"),
    Field("D_avg", "float32", (), "average difficulty, [0, 1]"),
    Field("cloud_seed", "int64", (), "Scene.make seed of the rebuilt point clouds, >= 0"),
    Field("scene_id", "int64", (), "rows of one cluttered scene share it"),
)
FIELD = {f.name: f for f in FIELDS}
NAMES = tuple(f.name for f in FIELDS)
STRING_FIELDS = tuple(f.name for f in FIELDS if f.dtype == "str")


def describe() -> str:
  """The field table as text (name, dtype, per-row shape, meaning)."""
  return "\n".join(f"{f.name:18s} {f.dtype:8s} {str(f.shape):14s} {f.meaning}" for f in FIELDS)


# --------------------------------------------------------------------------- hands


@functools.lru_cache(maxsize=64)
def hand_model(hand: str, hand_params: str = ""):
  """The HandModel (with graph features) a row's `hand` and `hand_params` name; cached."""
  from trojax.hand.library import load_hand

  if not hand_params:
    return load_hand(hand)
  from trojax.hand.features import link_features
  from trojax.hand.model import build_hand

  derived, rest, T_root_palm = hand_description(hand, hand_params)
  model = build_hand(derived, rest=rest, T_root_palm=T_root_palm)
  return dataclasses.replace(model, features=link_features(derived, model))


def hand_description(hand: str, hand_params: str = ""):
  """(HandDescription, rest, T_root_palm) of a row's hand, derived with `hand_params` if any."""
  from trojax.hand.library import load_description

  desc, rest, T_root_palm = load_description(hand)
  if hand_params:
    from trojax.hand.derive import derive_hand

    desc, _ = derive_hand(desc, **derive_params(hand_params))
  return desc, rest, T_root_palm


def derive_params(hand_params: str) -> dict:
  """hand_params JSON -> derive_hand keyword arguments (checked)."""
  try:
    params = json.loads(hand_params)
  except json.JSONDecodeError as e:
    raise TrojaxError(f"hand_params {hand_params!r}: not JSON ({e})") from None
  if not isinstance(params, dict) or set(params) - set(DERIVE_KEYS):
    raise TrojaxError(f"hand_params {hand_params!r}: expected a JSON object with keys among "
                      f"{DERIVE_KEYS}")
  return params


# --------------------------------------------------------------------------- packing


def pack_rows(rows) -> dict[str, np.ndarray]:
  """Row dicts (natural values) -> schema columns, for writers.

  A row gives every field except that `hand_params` defaults to '', `scene_dims` may be shorter
  than 4 (zero-padded), and obstacles come either as `obstacles` = [(id, T_world_obstacle), ...]
  or as `obstacle_ids` / `T_world_obstacles` of any length <= MAX_OBSTACLES (padded);
  `num_obstacles` is derived. Casts to the schema dtypes; does not validate (write_shard does).
  """
  rows = list(rows)
  if not rows:
    raise TrojaxError("pack_rows: no rows")
  out = {name: [] for name in NAMES}
  for i, r in enumerate(rows):
    r = dict(r)
    r.setdefault("hand_params", "")
    if "obstacles" in r:
      obs = list(r.pop("obstacles"))
      r["obstacle_ids"] = [o for o, _ in obs]
      r["T_world_obstacles"] = [T for _, T in obs]
    ids = list(r.get("obstacle_ids", []))
    T_obs = np.asarray(r.get("T_world_obstacles", np.zeros((0, 4, 4))), np.float64).reshape(-1, 4, 4)
    if len(ids) != len(T_obs) or len(ids) > MAX_OBSTACLES:
      raise TrojaxError(f"pack_rows: row {i}: {len(ids)} obstacle ids and {len(T_obs)} poses; "
                        f"expected as many of each, at most {MAX_OBSTACLES}")
    r["num_obstacles"] = len(ids)
    r["obstacle_ids"] = ids + [""] * (MAX_OBSTACLES - len(ids))
    r["T_world_obstacles"] = np.concatenate([T_obs, np.tile(np.eye(4), (MAX_OBSTACLES - len(ids), 1, 1))])
    dims = np.asarray(r.get("scene_dims", ()), np.float64).ravel()
    if len(dims) > 4:
      raise TrojaxError(f"pack_rows: row {i}: scene_dims has {len(dims)} values, at most 4")
    r["scene_dims"] = np.concatenate([dims, np.zeros(4 - len(dims))])
    missing = [n for n in NAMES if n not in r]
    if missing:
      raise TrojaxError(f"pack_rows: row {i} lacks fields {missing}")
    for n in NAMES:
      out[n].append(r[n])
  return {n: (np.array(v, dtype=str) if FIELD[n].dtype == "str" else np.array(v, dtype=FIELD[n].dtype))
          for n, v in out.items()}


# --------------------------------------------------------------------------- validation


def _fail(where, field: str, msg: str, row=None):
  at = "" if row is None else f", row {int(row)}"
  raise TrojaxError(f"{where}: field {field!r}{at}: {msg}")


def _first(bad: np.ndarray) -> int | None:
  """First row where a per-row (or per-element) bad mask holds, or None."""
  bad = np.asarray(bad).reshape(len(bad), -1).any(axis=1)
  return int(np.argmax(bad)) if bad.any() else None


def _rigid_bad(T: np.ndarray) -> np.ndarray:
  """(N,...,4,4) -> (N,...) True where T is not a rigid transform."""
  R = T[..., :3, :3]
  ortho = np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max(axis=(-2, -1))
  last = np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
  return (ortho > RIGID_TOLERANCE) | (np.linalg.det(R) <= 0) | (last > RIGID_TOLERANCE)


def _check_layout(columns: Mapping, where) -> int:
  """Presence, dtypes and the J-free shapes; returns the row count."""
  if not isinstance(columns, Mapping):
    raise TrojaxError(f"{where}: expected a mapping of field name -> array, got {type(columns).__name__}")
  for name in NAMES:
    if name not in columns:
      _fail(where, name, f"missing (schema v{SCHEMA_VERSION} requires it)")
  extra = sorted(set(columns) - set(NAMES))
  if extra:
    _fail(where, extra[0], f"not a schema v{SCHEMA_VERSION} field (fields: {', '.join(NAMES)})")
  n = None
  for f in FIELDS:
    a = columns[f.name]
    if not isinstance(a, np.ndarray):
      _fail(where, f.name, f"expected a numpy array, got {type(a).__name__}")
    ok = a.dtype.kind == "U" if f.dtype == "str" else a.dtype == np.dtype(f.dtype)
    if not ok:
      _fail(where, f.name, f"dtype {a.dtype}, expected {f.dtype}")
    n = a.shape[0] if (n is None and a.ndim) else n
    shape = tuple(a.shape[1 + i] if s == "J" and a.ndim > 1 + i else s for i, s in enumerate(f.shape))
    if a.ndim != 1 + len(f.shape) or a.shape != (n, *shape):
      _fail(where, f.name, f"shape {a.shape}, expected ({n}, {', '.join(map(str, f.shape))})")
  if not n:
    raise TrojaxError(f"{where}: a shard needs at least one row (a unit with no result returns None)")
  return n


def _check_hand(columns, where):
  """One hand per shard; q's width and joint limits against that hand."""
  for name in ("hand", "hand_params"):
    col = columns[name]
    r = _first(col != col[0])
    if r is not None:
      _fail(where, name, f"{col[r]!r} differs from row 0's {col[0]!r}: a shard holds one hand", r)
  try:
    hand = hand_model(str(columns["hand"][0]), str(columns["hand_params"][0]))
  except TrojaxError as e:
    _fail(where, "hand", f"cannot load hand {str(columns['hand'][0])!r}: {e}", 0)
  q = columns["q"]
  if q.shape[1] != hand.num_joints:
    _fail(where, "q", f"{q.shape[1]} values per row, hand {hand.name!r} has {hand.num_joints} "
          f"joints {list(hand.joint_names)}", 0)
  r = _first(~np.isfinite(q))
  if r is not None:
    _fail(where, "q", "NaN or infinite value", r)
  out = (q < hand.lower - Q_TOLERANCE) | (q > hand.upper + Q_TOLERANCE)
  r = _first(out)
  if r is not None:
    j = int(np.argmax(out[r]))
    _fail(where, "q", f"joint {hand.joint_names[j]!r} = {q[r, j]:.6g} outside its limits "
          f"[{hand.lower[j]:.6g}, {hand.upper[j]:.6g}] (+-{Q_TOLERANCE})", r)
  return hand


def _check_ids(where, name: str, ids: np.ndarray, rows: np.ndarray) -> None:
  from trojax.data.objects import parse

  for oid in np.unique(ids):
    try:
      parse(str(oid))
    except TrojaxError as e:
      _fail(where, name, str(e), rows[np.argmax(ids == oid)])


def _check_scene(columns, where) -> None:
  st, dims = columns["scene_type"], columns["scene_dims"]
  r = _first(~np.isin(st, SCENE_TYPES))
  if r is not None:
    _fail(where, "scene_type", f"{st[r]!r} is not one of {SCENE_TYPES}", r)
  used = np.array([SCENE_DIMS[s] for s in st])
  in_use = np.arange(4)[None] < used[:, None]
  r = _first(in_use & ~(dims > 0))
  if r is not None:
    _fail(where, "scene_dims", f"{dims[r].tolist()}: a {st[r]} needs {used[r]} positive dims", r)
  r = _first(~in_use & (dims != 0))
  if r is not None:
    _fail(where, "scene_dims", f"{dims[r].tolist()}: padding past a {st[r]}'s {used[r]} dims must be 0", r)


def _check_obstacles(columns, where) -> None:
  n, ids, T = columns["num_obstacles"], columns["obstacle_ids"], columns["T_world_obstacles"]
  r = _first((n < 0) | (n > MAX_OBSTACLES))
  if r is not None:
    _fail(where, "num_obstacles", f"{n[r]} not in [0, {MAX_OBSTACLES}]", r)
  used = np.arange(MAX_OBSTACLES)[None] < n[:, None]
  r = _first(used & (ids == ""))
  if r is not None:
    _fail(where, "obstacle_ids", f"empty id among the first num_obstacles = {n[r]}", r)
  r = _first(~used & (ids != ""))
  if r is not None:
    _fail(where, "obstacle_ids", f"id past num_obstacles = {n[r]} (padding must be '')", r)
  r = _first(~used & np.any(T != np.eye(4), axis=(-2, -1)))
  if r is not None:
    _fail(where, "T_world_obstacles", f"pose past num_obstacles = {n[r]} (padding must be identity)", r)
  r = _first(used & _rigid_bad(T))
  if r is not None:
    _fail(where, "T_world_obstacles", "not a rigid transform (orthonormal rotation, det +1, "
          "last row 0 0 0 1)", r)
  rows = np.broadcast_to(np.arange(len(n))[:, None], ids.shape)
  _check_ids(where, "obstacle_ids", ids[used], rows[used])


def validate(columns: Mapping, *, where="columns"):
  """Check a shard's columns against schema v1; returns the shard's HandModel.

  Presence, dtypes, shapes, finite values, rigid transforms, value ranges, padding, object ids
  and q against the hand's joint count and limits. Raises TrojaxError naming `where` (the file),
  the field and the first bad row.
  """
  n = _check_layout(columns, where)
  for f in FIELDS:
    a = columns[f.name]
    if a.dtype.kind == "f":
      r = _first(~np.isfinite(a))
      if r is not None:
        _fail(where, f.name, "NaN or infinite value", r)
  hand = _check_hand(columns, where)
  for name in ("T_world_object", "T_world_root"):
    r = _first(_rigid_bad(columns[name]))
    if r is not None:
      _fail(where, name, "not a rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)", r)
  for name in DIFFICULTY:
    r = _first((columns[name] < 0) | (columns[name] > 1))
    if r is not None:
      _fail(where, name, f"{columns[name][r]:.6g} outside [0, 1]", r)
  r = _first(~np.isin(columns["grasp_type"], (0, 1)))
  if r is not None:
    _fail(where, "grasp_type", f"{columns['grasp_type'][r]} is not 0 (power) or 1 (precision)", r)
  r = _first(columns["cloud_seed"] < 0)
  if r is not None:
    _fail(where, "cloud_seed", f"{columns['cloud_seed'][r]} is negative", r)
  _check_ids(where, "target_id", columns["target_id"], np.arange(n))
  _check_scene(columns, where)
  _check_obstacles(columns, where)
  return hand
