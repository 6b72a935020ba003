"""`python -m trojax.data.generate`: the three-stage grasp-data pipeline into a dataset folder.

  python -m trojax.data.generate --preset tiny --out DIR            (CPU, a few minutes)
  python -m trojax.data.generate --preset gpu --out DIR [--hand allegro,barrett] [--objects 'gpu[:64]']
                                 [--workers 4]   (one process per hand: trojax.data.workers)

Stages (supplementary B.1) and where they live:
  1. floating grasps: one PPO policy per (hand, object subset <= 128, grasp type),
     trojax.data.floating on trojax.sim.grasp_env, kept when they hold the force check;
  2. tabletop filtering: resting poses dropped in MJX, every floating grasp carried into them,
     those through the table dropped, trojax.data.tabletop;
  3. clutter: a table, shelf or box scene per group of grasps with 15-25 obstacles settled
     outside the forbidden region, trojax.scene.clutter; a row is kept when its grasp passes the
     clutter check in its scene;
then the difficulty terms (trojax.scene.difficulty) and one shard per (hand, object).

Resumable: stage 1 writes `DIR/floating/<hand>-<type>-<subset>.npz` atomically and is skipped
when that file exists; stages 2-3 run as trojax.data.shards units (one per hand and object), so
after a kill the finished shards stay and the unfinished unit is redone. Every unit draws from a
seed derived from (preset seed, unit name), so a resumed run writes the same dataset as an
uninterrupted one. The closing summary (grasps per object and stage, yields, time) is printed
and written to DIR/summary.json, the Fig. 2 histograms to DIR/difficulty.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from trojax.errors import TrojaxError

GRASP_TYPES = ("power", "precision")
KINDS = ("table", "shelf", "box")


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
  hands: tuple[str, ...]
  objects: str  # a set name, NAME[:N] or ';'-separated ids (trojax.data.objects.object_set)
  grasp_types: tuple[str, ...] = GRASP_TYPES
  iterations: int = 12  # PPO iterations per policy
  num_envs: int = 64
  subset: int = 128  # objects per policy (supplementary B.1: at most 128)
  resting_poses: int = 128  # drops per object (stage 2)
  floating_per_object: int = 16  # floating grasps per object and type carried into stage 2
  tabletop_per_object: int = 16  # stage-2 rows per object carried into stage 3
  scene_group: int = 4  # stage-3 grasps sharing one environment and obstacle set (one MJX batch)
  num_obstacles: int | None = None  # None: 15-25 drawn per scene group
  obstacle_pool: str = "obstacles"
  seed: int = 0
  # Subsets of one primitive kind each: the grasp env then lists contact pairs for that kind only
  # (1.9x cheaper steps), at one policy (one compile) per kind present.
  group_by_kind: bool = False
  validate: bool = True  # keep the stage-1 grasps that hold the force check (floating.holds)
  # Keep a stage-3 row only if its grasp passes the clutter check in its scene (C MuJoCo, protocol
  # defaults; about 0.1-0.2 s a row on one CPU core).
  clutter_check: bool = True
  # Stage 1's approach aim (trojax.sim.grasp_env.EnvConfig.aim): the palm point facing the object
  # at the start, or "calibrate" (one zero-action rollout per hand picks it).
  aim: tuple[float, float, float] | str = (0.0, 0.0, 0.0)


PRESETS = {
    # CPU: one procedural three-finger hand, six primitives, power grasps only (a second policy
    # would compile a second program: minutes on two cores), 16 drops per object. Four floating
    # grasps per object: since stage 1 relaxes its grasps (18 kept per object, not 4), eight made
    # stages 2-3 60 s slower (296 s against 237 s on 2 cores, 2026-12-16) for 10 annotations, not 11.
    "tiny": GenerateConfig(hands=("procedural:1",), objects="tiny", grasp_types=("power",),
                           iterations=12, num_envs=128, resting_poses=16, floating_per_object=4,
                           tabletop_per_object=4, scene_group=4, num_obstacles=15,
                           obstacle_pool="primitives"),
    # GPU: four library hands, 128 primitives (5-10 cm), both grasp types. Mixed-kind subsets:
    # one policy (one compile) per hand and type. With one-kind subsets (group_by_kind, 1.9x
    # cheaper env steps) stage 1 of one hand took 421 s on the H100 for six policies, mostly
    # compiles (docs/BENCHMARKS.md, data generation); mixed subsets compile a third as many.
    "gpu": GenerateConfig(hands=("allegro", "barrett", "schunk_svh", "shadow"), objects="gpu",
                          iterations=16, num_envs=512, resting_poses=128, floating_per_object=16,
                          tabletop_per_object=16, scene_group=16, aim="calibrate"),
}


def unit_seed(base: int, name: str) -> int:
  """A 63-bit seed from (preset seed, unit name): stable across runs, machines and orders."""
  h = hashlib.sha256(f"{base}:{name}".encode()).digest()
  return int.from_bytes(h[:8], "little") >> 1


def _safe(name: str) -> str:
  return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


# --------------------------------------------------------------------------- stage 1


def _floating_path(out: Path, hand: str, grasp_type: str, k: int) -> Path:
  return out / "floating" / f"{_safe(hand)}-{grasp_type}-{k:03d}.npz"


def stage1(cfg: GenerateConfig, out: Path, hand_name: str, ids: tuple[str, ...], *, progress=True,
           check_workers: int = 1, on_lowered=None) -> dict:
  """Floating grasps for every (type, subset) of one hand, cached on disk -> {type: [arrays]}.
  check_workers: processes for the force check of the saved grasps (the same grasps with any).
  on_lowered: called once each policy's PPO iteration is traced, before XLA compiles it."""
  from trojax.data.floating import FloatingConfig, floating_grasps
  from trojax.hand.library import load_hand
  from trojax.sim.grasp_env import EnvConfig

  hand = load_hand(hand_name)
  results = {t: [] for t in cfg.grasp_types}
  subsets = _subsets(ids, cfg.subset, cfg.group_by_kind)
  for t in cfg.grasp_types:
    for k, sub in enumerate(subsets):
      path = _floating_path(out, hand_name, t, k)
      if not path.exists():
        name = f"floating/{hand_name}/{t}/{k}"
        fc = FloatingConfig(iterations=cfg.iterations, seed=unit_seed(cfg.seed, name) % (2**31),
                            ppo=dataclasses.replace(FloatingConfig().ppo, num_envs=cfg.num_envs),
                            validate=cfg.validate, check_workers=check_workers)
        if progress:
          print(f"stage 1: {hand_name} {t} grasps on {len(sub)} objects, {cfg.iterations} PPO iterations")
        g = floating_grasps(hand, sub, t, fc, env_config=EnvConfig(aim=cfg.aim), progress=progress,
                            on_lowered=on_lowered)
        steps = np.array([-1 if s is None else s for s in g.steps_to_half], np.int64)
        curve = np.array([[h["episode_return"], float(np.sum(h["terminal_sum/success"])), h["episodes"]]
                          for h in g.history], np.float64)
        _save_npz(path, object_ids=np.array(sub), object_index=g.object_index, T_object_root=g.T_object_root,
                  q=g.q, steps_to_half=steps, budget=np.int64(g.budget), success_rate=g.success_rate,
                  curve=curve, saved_by_object=g.saved_by_object, rejected_by_object=g.rejected_by_object)
      with np.load(path) as z:
        if cfg.validate and "saved_by_object" not in z.files:
          raise TrojaxError(f"{path}: stage-1 grasps from before validation (no saved_by_object); "
                            f"generate into a new folder, or set validate=False to use them as they are")
        results[t].append({k: z[k] for k in z.files})
  return results


def _subsets(ids: tuple[str, ...], size: int, by_kind: bool) -> list[tuple[str, ...]]:
  """Chunks of at most `size` ids, in order; with by_kind, each chunk holds one kind."""
  from trojax.data.objects import parse

  groups = {}
  for i in ids:
    groups.setdefault(parse(i)[0] if by_kind else "", []).append(i)
  return [tuple(g[j:j + size]) for g in groups.values() for j in range(0, len(g), size)]


def _save_npz(path: Path, **arrays) -> None:
  path.parent.mkdir(parents=True, exist_ok=True)
  tmp = path.with_name(f".{path.name}.tmp")
  with open(tmp, "wb") as f:
    np.savez(f, **arrays)
    f.flush()
    os.fsync(f.fileno())
  os.replace(tmp, path)


def _per_object(results: dict, ids: tuple[str, ...]) -> dict:
  """{object id: {'grasps': {type: (T_object_root (G,4,4), q (G,J))}, 'saved': int, 'moved': int,
  'deep': int (saved episodes validation rejected, by why), 'steps': {type: int|None}, 'budget': int}}."""
  out = {i: {"grasps": {}, "saved": 0, "moved": 0, "deep": 0, "steps": {}, "budget": 0} for i in ids}
  for t, parts in results.items():
    for p in parts:
      sub = [str(s) for s in p["object_ids"]]
      for k, oid in enumerate(sub):
        sel = p["object_index"] == k
        out[oid]["grasps"][t] = (p["T_object_root"][sel], p["q"][sel])
        # Episodes saved before validation (stage-1 files from before it: the rows themselves).
        out[oid]["saved"] += int(p["saved_by_object"][k]) if "saved_by_object" in p else int(sel.sum())
        if "rejected_by_object" in p:  # stage-1 files from before 2026-12-15 lack it
          out[oid]["moved"] += int(p["rejected_by_object"][k, 0])
          out[oid]["deep"] += int(p["rejected_by_object"][k, 1])
        s = int(p["steps_to_half"][k])
        out[oid]["steps"][t] = None if s < 0 else s
        out[oid]["budget"] = max(out[oid]["budget"], int(p["budget"]))
  return out


# --------------------------------------------------------------------------- stages 2-3


def _unit(cfg: GenerateConfig, hand_name: str, oid: str, floating: dict, name: str):
  """Stages 2-3 and difficulty for one (hand, object) -> (columns or None, stage counts)."""
  from trojax.data import schema
  from trojax.data.tabletop import resting_poses, tabletop_filter
  from trojax.hand.library import load_hand
  from trojax.scene.clutter import build_scenes
  from trojax.scene.difficulty import scene_difficulty

  hand = load_hand(hand_name)
  rng = np.random.default_rng(unit_seed(cfg.seed, name))
  counts = {"floating_saved": floating["saved"], "floating_rejected_moved": floating["moved"],
            "floating_rejected_deep": floating["deep"], "floating": 0, "tabletop_candidates": 0, "tabletop": 0,
            "clutter_tried": 0, "clutter_built": 0, "clutter": 0, "obstacles_kept": 0}
  T_or, qs, types = [], [], []
  for t, (T, q) in sorted(floating["grasps"].items()):
    counts["floating"] += len(T)
    pick = rng.permutation(len(T))[:cfg.floating_per_object]
    T_or.append(T[pick])
    qs.append(q[pick])
    types += [GRASP_TYPES.index(t)] * len(pick)
  if not types:
    return None, counts
  T_or, qs, types = np.concatenate(T_or), np.concatenate(qs), np.asarray(types)
  poses = resting_poses(oid, cfg.resting_poses, seed=int(rng.integers(2**31)))
  tab = tabletop_filter(hand, T_or, qs, poses, seed=int(rng.integers(2**31)))
  counts["tabletop_candidates"] = len(T_or) * len(poses)
  counts["tabletop"] = len(tab)
  if not len(tab):
    return None, counts
  pick = rng.permutation(len(tab))[:cfg.tabletop_per_object]
  steps = (floating["steps"].get("power"), floating["steps"].get("precision"))
  rows = []
  # A group shares its environment and obstacle ids; each row is a scene of its own (the target
  # in its own resting pose, obstacles settled around it), hence its own scene_id.
  for g0 in range(0, len(pick), cfg.scene_group):
    grp = pick[g0:g0 + cfg.scene_group]
    kind = KINDS[int(rng.integers(len(KINDS)))]
    scenes = build_scenes(hand, oid, tab.T_world_object[grp], tab.T_world_root[grp], tab.q[grp], kind=kind,
                          pool=cfg.obstacle_pool, num_obstacles=cfg.num_obstacles,
                          seed=int(rng.integers(2**31)), pad_to=_settle_bodies(cfg))
    counts["clutter_tried"] += len(grp)
    for j, cs in enumerate(scenes):
      if cs is None:
        continue
      cloud_seed = int(rng.integers(2**31))  # drawn before the check: the stream never depends on it
      scene = cs.scene(seed=cloud_seed)
      counts["clutter_built"] += 1
      if cfg.clutter_check and not _passes_clutter(hand, scene, cs.T_world_root, cs.q):
        continue
      d = scene_difficulty(scene, steps_to_half=steps, budget=floating["budget"])
      counts["clutter"] += 1
      counts["obstacles_kept"] += len(cs.obstacle_ids)
      rows.append(dict(hand=hand_name, grasp_type=int(types[tab.grasp_index[grp[j]]]), target_id=oid,
                       T_world_object=cs.T_world_object, scene_type=cs.env.kind, scene_dims=cs.env.dims,
                       obstacles=list(zip(cs.obstacle_ids, cs.T_world_obstacles)),
                       T_world_root=cs.T_world_root, q=np.clip(cs.q, hand.lower, hand.upper),
                       D_obj=d["D_obj"], D_env_prox=d["D_env_prox"], D_env_enc=d["D_env_enc"],
                       D_env=d["D_env"], D_avg=d["D_avg"], cloud_seed=cloud_seed,
                       scene_id=unit_seed(cfg.seed, f"{name}/{g0}/{j}") % (2**62)))
  return (schema.pack_rows(rows) if rows else None), counts


def _settle_bodies(cfg: GenerateConfig) -> int:
  """Bodies in a unit's clutter settle model: the fixed obstacle count, or the range's maximum
  when every scene group draws its own count (the rest parked), so that one program per
  environment kind serves every count (on an H100 each program is a compile of its own)."""
  from trojax.scene.clutter import NUM_OBSTACLES

  return cfg.num_obstacles if cfg.num_obstacles is not None else NUM_OBSTACLES[1]


def _warm_settles(cfg: GenerateConfig, ids: tuple[str, ...], kinds: tuple[str, ...] = KINDS,
                  gate: threading.Event | None = None) -> None:
  """Compile the MJX settle programs that stages 2-3 share across units, while stage 1 runs
  (its PPO compile keeps one core busy for ~100 s on a CPU and leaves the other idle): the
  tabletop drop of the first object of each primitive kind (sizes are data, but MuJoCo's derived
  body flags can still split a kind: box:0.08,0.05,0.05 compiles apart from box:0.05,0.06,0.07;
  mesh objects compile one each and are left to their units) and the clutter settle of each
  environment kind (box geometry: one program per kind for `_settle_bodies` bodies).
  A failure here is left to the unit that hits it again, which reports it. The thread waits for
  `gate` (set once stage 1's PPO is traced): both traces hold the GIL, XLA's compiles do not."""
  from trojax.data.objects import object_set, parse, scene_object
  from trojax.data.tabletop import DROP_OPTIONS
  from trojax.scene.clutter import ClutterOptions
  from trojax.scene.scene import EnvSpec
  from trojax.sim.settle import settler

  if gate is not None:
    gate.wait()
  try:
    first = {}
    for oid in ids:
      kind = parse(oid)[0] if ":" in oid else None
      if kind in ("box", "sphere", "capsule"):
        first.setdefault(kind, oid)
    for oid in first.values():
      settler([scene_object(oid)], "table", options=DROP_OPTIONS).compile(cfg.resting_poses)
    if ids:
      pool = object_set(cfg.obstacle_pool)
      obstacles = [scene_object(pool[k % len(pool)]) for k in range(_settle_bodies(cfg))]
      for kind in kinds:
        settler(obstacles, EnvSpec(kind), [scene_object(ids[0])], ClutterOptions().settle).compile(cfg.scene_group)
  except Exception:  # noqa: BLE001
    pass


def _passes_clutter(hand, scene, T_world_root, q) -> bool:
  """The row's grasp passes the clutter protocol in its own scene (C MuJoCo, protocol defaults)."""
  from trojax.sim.check import reference_check_grasps

  # q within the limits' rounding tolerance is clipped by the check itself.
  rep = reference_check_grasps(hand, scene, np.asarray(T_world_root)[None], np.asarray(q)[None],
                               protocol="clutter")
  return bool(rep.success[0])


# --------------------------------------------------------------------------- the run


class OutOfTime(TrojaxError):
  """The time budget ran out between units; what finished is on disk (resume to go on)."""


def generate(cfg: GenerateConfig, out, *, progress: bool = True, budget_s: float | None = None,
             check_workers: int = 1, warm: Callable[[], None] | None = None) -> dict:
  """Run the pipeline into `out` (resuming what is there) -> the summary dict.

  budget_s: start no unit after this many seconds; then raise OutOfTime (finished units kept,
  the summary of what is done in DIR/summary.json). warm(): more to compile in the thread that
  compiles the settle programs during stage 1, after them (the main job's sampler); what it
  raises is dropped, and left to whoever runs the same program for real."""
  from trojax.data.objects import object_set
  from trojax.data.shards import MANIFEST, read_manifest, run_units
  from trojax.data.workers import GROUPS
  from trojax.hand.library import load_hand

  out = Path(out)
  ids = object_set(cfg.objects)
  for h in cfg.hands:
    load_hand(h)  # a bad name fails before any work
  bad = [t for t in cfg.grasp_types if t not in GRASP_TYPES]
  if bad:
    raise TrojaxError(f"grasp types {bad}: expected a subset of {GRASP_TYPES}")
  if isinstance(check_workers, bool) or not isinstance(check_workers, int) or check_workers < 1:
    raise TrojaxError(f"check_workers: expected a positive int, got {check_workers!r}")
  t0 = time.perf_counter()
  if (out / GROUPS).exists():
    raise TrojaxError(f"{out}: generated with --workers (one folder per hand group inside); resume it "
                      f"with the same --workers count")
  out.mkdir(parents=True, exist_ok=True)
  _check_config(out / "config.json", cfg)
  _write_json(out / "config.json", dataclasses.asdict(cfg))
  # Hand-major: a hand's policies train when its first unit runs, so a run cut short leaves
  # whole hands done (and stage 1 of a finished hand is never redone: its files are kept).
  per_hand, t_stage1 = {}, [0.0]
  # The settle warm-up starts once the first policy is traced, or when the first unit needs it
  # and stage 1 traced nothing (its files were there).
  gate = threading.Event()

  def floating(h):
    if h not in per_hand:
      ts = time.perf_counter()
      try:
        per_hand[h] = _per_object(stage1(cfg, out, h, ids, progress=progress, check_workers=check_workers,
                                         on_lowered=gate.set), ids)
      finally:  # an interrupted stage 1 still counts as stage 1
        t_stage1[0] += time.perf_counter() - ts
    return per_hand[h]

  def warm_all():
    _warm_settles(cfg, ids, KINDS, gate)
    if warm is not None:
      try:
        warm()
      except Exception:  # noqa: BLE001
        pass

  warming = threading.Thread(target=warm_all, name="trojax-settle-warm", daemon=True)
  warming.start()

  def unit(h, oid, name):
    if budget_s is not None and time.perf_counter() - t0 > budget_s:
      raise OutOfTime(f"time budget of {budget_s:.0f} s reached before unit {name}")
    grasps = floating(h)[oid]
    gate.set()
    warming.join()
    return _unit(cfg, h, oid, grasps, name)

  units = [(f"{h}/{oid}", lambda h=h, oid=oid: unit(h, oid, f"{h}/{oid}")) for h in cfg.hands for oid in ids]
  # Rows a resumed run found finished: the rate counts only what this call made in its time.
  before = _rows(read_manifest(out)) if (out / MANIFEST).exists() else 0
  try:
    run_units(out, units, progress=progress)
  finally:
    gate.set()  # a run that ends before any stage 1 must not leave the warm-up waiting
    # No manifest: the run failed before its first unit was recorded (in stage 1, say); a summary
    # would have nothing to say and reading it here would hide that run's own error.
    if (out / MANIFEST).exists():
      times = {"stage1_s": t_stage1[0], "stages23_s": time.perf_counter() - t0 - t_stage1[0]}
      summary = _summary(cfg, out, read_manifest(out), per_hand, times, before)
      _write_json(out / "summary.json", summary)
      _histograms(out)
  return summary


def _check_config(path: Path, cfg: GenerateConfig) -> None:
  """A folder resumes only under the configuration that started it. A field added to
  GenerateConfig after the folder was written counts as its default."""
  if not path.exists():
    return
  saved = json.loads(path.read_text())
  now = json.loads(json.dumps(dataclasses.asdict(cfg)))
  default = json.loads(json.dumps({f.name: f.default for f in dataclasses.fields(GenerateConfig)
                                   if f.default is not dataclasses.MISSING}, default=list))
  diff = sorted(k for k in set(saved) | set(now)
                if saved.get(k, default.get(k)) != now.get(k, default.get(k)))
  if diff:
    said = ", ".join(f"{k}: {saved.get(k, default.get(k))!r} there, {now.get(k)!r} here" for k in diff)
    raise TrojaxError(f"{path}: this folder was generated with another configuration ({said}); use a "
                      f"new --out folder (or delete it) to change the preset, hands or objects")


def _write_json(path: Path, obj) -> None:
  text = json.dumps(obj, indent=1, sort_keys=True)
  tmp = path.with_name(f".{path.name}.tmp")
  tmp.write_text(text)
  os.replace(tmp, path)


def _rows(manifest: dict) -> int:
  return sum(u["rows"] or 0 for u in manifest["units"])


def _summary(cfg, out: Path, manifest: dict, per_hand: dict, times: dict, before: int = 0) -> dict:
  stages = {}
  per_object = {}
  for u in manifest["units"]:
    info = u.get("info") or {}
    for k, v in info.items():
      stages[k] = stages.get(k, 0) + v
    per_object[u["name"]] = {"floating": info.get("floating", 0), "tabletop": info.get("tabletop", 0),
                             "clutter": u["rows"] or 0}
  rows = _rows(manifest)
  finished = sum(bool(u["done"]) for u in manifest["units"])
  wall = sum(times.values())
  return {"annotations": rows, "annotations_this_run": rows - before, "units_done": finished,
          "units": len(manifest["units"]), "stages": stages, "yields": _yields(stages), "per_unit": per_object,
          "time_s": times, "annotations_per_hour": (rows - before) / max(wall, 1e-9) * 3600.0,
          "hands": list(cfg.hands), "objects": cfg.objects}


def _yields(stages: dict) -> dict:
  return {
      "floating (hold the force check / saved)": stages.get("floating", 0) / max(stages.get("floating_saved", 0), 1),
      "tabletop (kept / grasps x poses)": stages.get("tabletop", 0) / max(stages.get("tabletop_candidates", 0), 1),
      "clutter (scenes / grasps tried)": stages.get("clutter_built", stages.get("clutter", 0)) / max(stages.get("clutter_tried", 0), 1),
      "clutter check (pass / scenes)": stages.get("clutter", 0) / max(stages.get("clutter_built", 0), 1),
  }


def _histograms(out: Path) -> None:
  from trojax.data import load
  from trojax.scene.difficulty import plot_histograms

  try:
    ds = load(out, partial=True)
  except TrojaxError:
    return
  if len(ds):
    c = ds.columns
    try:
      plot_histograms({k: np.asarray(c[k]) for k in ("D_obj", "D_env", "D_avg")}, out / "difficulty.png")
    except ImportError as e:  # matplotlib is optional for the pipeline itself
      print(f"difficulty histograms skipped: {e}")


def _print_summary(s: dict) -> None:
  print(f"\n{s['annotations']} annotations ({s['units_done']}/{s['units']} units); stage counts: " +
        ", ".join(f"{k} {v}" for k, v in s["stages"].items()))
  for k, v in s["yields"].items():
    print(f"  yield {k}: {v:.1%}")
  print("  per hand/object (floating -> tabletop -> clutter):")
  for k, v in s["per_unit"].items():
    print(f"    {k}: {v['floating']} -> {v['tabletop']} -> {v['clutter']}")
  t = s["time_s"]
  wall = f"wall {t['wall_s']:.0f} s over {s['workers']} workers; summed: " if "wall_s" in t else ""
  print(f"  time: {wall}stage 1 {t['stage1_s']:.0f} s, stages 2-3 {t['stages23_s']:.0f} s; "
        f"{s['annotations_this_run']} annotations made in this call, {s['annotations_per_hour']:.0f}/hour")


def parse_args(argv=None) -> tuple[GenerateConfig, argparse.Namespace]:
  """The command line -> (the preset with its overrides, the parsed arguments)."""
  p = argparse.ArgumentParser(prog="python -m trojax.data.generate", description=__doc__.split("\n")[0])
  p.add_argument("--preset", choices=sorted(PRESETS), default="tiny")
  p.add_argument("--out", required=True, help="dataset folder (created; resumed when it exists)")
  p.add_argument("--hand", help="comma-separated hand names (default: the preset's)")
  p.add_argument("--objects", help="object set name, NAME[:N] (its first N) or ';'-separated ids "
                 "(default: the preset's)")
  p.add_argument("--seed", type=int, help="base seed (default: the preset's)")
  p.add_argument("--iterations", type=int, help="PPO iterations per policy (default: the preset's)")
  p.add_argument("--budget", type=float, help="seconds: start no unit after this (resume later)")
  p.add_argument("--num-envs", type=int, help="PPO environments (default: the preset's)")
  p.add_argument("--grasp-types", help="comma-separated subset of power,precision (default: the preset's)")
  p.add_argument("--workers", type=int, default=1, help="processes, each on its share of the hands, "
                 "into OUT/<hands>/ (trojax.data.workers; load(OUT) reads them all)")
  p.add_argument("--check-workers", type=int, default=1, help="processes (per worker) for stage 1's "
                 "force check of the saved grasps, C MuJoCo; the same dataset with any count")
  a = p.parse_args(argv)
  if a.check_workers < 1:
    p.error(f"--check-workers: expected a positive count, got {a.check_workers}")
  cfg = PRESETS[a.preset]
  over = {}
  if a.hand:
    over["hands"] = tuple(h.strip() for h in a.hand.split(",") if h.strip())
  if a.objects:
    over["objects"] = a.objects
  if a.seed is not None:
    over["seed"] = a.seed
  if a.iterations is not None:
    over["iterations"] = a.iterations
  if a.num_envs is not None:
    over["num_envs"] = a.num_envs
  if a.grasp_types:
    over["grasp_types"] = tuple(t.strip() for t in a.grasp_types.split(",") if t.strip())
  return dataclasses.replace(cfg, **over), a


def main(argv=None) -> int:
  cfg, a = parse_args(argv)
  if a.workers != 1:
    return _main_workers(cfg, a)
  try:
    _print_summary(generate(cfg, a.out, budget_s=a.budget, check_workers=a.check_workers))
  except OutOfTime as e:
    _print_summary(json.loads((Path(a.out) / "summary.json").read_text()))
    print(f"stopped: {e}; run the same command again to resume", file=sys.stderr)
    return 3
  except TrojaxError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  print(f"dataset: {a.out} (trojax.data.load), histograms: {Path(a.out) / 'difficulty.png'}")
  return 0


def _main_workers(cfg: GenerateConfig, a) -> int:
  from trojax.data import workers

  try:
    rc, summary = workers.run(cfg, a.preset, a.out, workers=a.workers, budget_s=a.budget,
                              check_workers=a.check_workers)
  except TrojaxError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  _print_summary(summary)
  if rc == 3:
    print("stopped: a worker reached the time budget; run the same command again to resume", file=sys.stderr)
  elif rc == 0:
    print(f"dataset: {a.out} (trojax.data.load), histograms: {Path(a.out) / 'difficulty.png'}")
  return rc


if __name__ == "__main__":
  sys.exit(main())
