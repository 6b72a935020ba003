"""`generate --workers N`: one generation process per group of hands, side by side on one machine.

Why processes: a generation run is mostly serial host work between short device calls (an XLA
compile per PPO policy, per dropped object and per settled scene structure; the C MuJoCo force
and clutter checks), so one process leaves a GPU idle and all but one CPU core unused. Hands are
independent (stage 1 trains one policy per hand; stages 2-3 run per hand and object), so N
processes over disjoint hands overlap their compiles and checks, and share the GPU.

Layout: `OUT/<hands>/` is an ordinary dataset folder per worker (its own config.json, manifest,
floating/ and shards, resumable on its own), and `trojax.data.load(OUT)` reads their union.
`OUT/config.json` and `OUT/workers.json` record the whole run's configuration and its hand
groups (a resume must match both);
`OUT/summary.json` merges the workers' summaries, with the wall time of the whole run (of this
call, when resumed). An interrupted parent interrupts its workers, which keep what finished. Each
worker's output goes to `OUT/<hands>/generate.log`; the parent shows one progress bar over every
worker's units, read from their manifests (written atomically, so a read never sees half).
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from trojax.data.shards import MANIFEST
from trojax.errors import TrojaxError


def groups(hands: tuple[str, ...], workers: int) -> list[tuple[str, ...]]:
  """Hands dealt round-robin into min(workers, len(hands)) non-empty groups, order kept."""
  if workers < 1:
    raise TrojaxError(f"--workers {workers}: expected a positive count")
  n = min(workers, len(hands))
  return [tuple(hands[i::n]) for i in range(n)]


def folder_name(group: tuple[str, ...]) -> str:
  from trojax.data.generate import _safe

  return "+".join(_safe(h) for h in group)


def child_argv(cfg, preset: str, out: Path, group: tuple[str, ...], budget_s: float | None,
               check_workers: int = 1) -> list[str]:
  """The command line of one worker: the whole configuration spelled out, its hands only."""
  argv = [sys.executable, "-m", "trojax.data.generate", "--preset", preset, "--out", str(out / folder_name(group)),
          "--hand", ",".join(group), "--objects", cfg.objects, "--seed", str(cfg.seed),
          "--iterations", str(cfg.iterations), "--num-envs", str(cfg.num_envs),
          "--grasp-types", ",".join(cfg.grasp_types), "--check-workers", str(check_workers)]
  if budget_s is not None:
    argv += ["--budget", str(budget_s)]
  return argv


def child_env(n: int) -> dict[str, str]:
  """The worker's environment: a 1/n share of the accelerator's memory (unless set already)."""
  env = dict(os.environ)
  env.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", f"{min(0.75, 0.9 / n):.3f}")
  env.setdefault("PYTHONUNBUFFERED", "1")
  return env


def merge(summaries: list[dict], wall_s: float, hands: tuple[str, ...], objects: str) -> dict:
  """The workers' summary.json files as one: counts summed, yields recomputed, times summed
  (process time) beside the whole run's wall time; annotations/hour: those made in this call
  over its wall time."""
  from trojax.data.generate import _yields

  stages: dict[str, int] = {}
  for s in summaries:
    for k, v in s["stages"].items():
      stages[k] = stages.get(k, 0) + v
  rows = sum(s["annotations"] for s in summaries)
  made = sum(s.get("annotations_this_run", s["annotations"]) for s in summaries)
  time_s = {k: sum(s["time_s"][k] for s in summaries) for k in ("stage1_s", "stages23_s")}
  time_s["wall_s"] = wall_s
  return {"annotations": rows, "annotations_this_run": made, "units_done": sum(s["units_done"] for s in summaries),
          "units": sum(s["units"] for s in summaries), "stages": stages, "yields": _yields(stages),
          "per_unit": {k: v for s in summaries for k, v in s["per_unit"].items()}, "time_s": time_s,
          "annotations_per_hour": made / max(wall_s, 1e-9) * 3600.0, "hands": list(hands),
          "objects": objects, "workers": len(summaries)}


GROUPS = "workers.json"  # the hand groups, one per worker folder


def _check_groups(path: Path, parts: list[tuple[str, ...]]) -> None:
  """A folder resumes only with the hand groups that started it: other groups would write other
  worker folders beside the old ones, and load(OUT) would read the same hands twice."""
  if not path.exists():
    return
  old, new = json.loads(path.read_text()), [list(g) for g in parts]
  if old != new:
    raise TrojaxError(f"{path}: this folder was generated with the hand groups {old}, not {new}; resume "
                      f"with the same --workers count, or use a new --out folder")


def _units(folder: Path) -> list[dict]:
  """A hand group's manifest units; none while its worker is still in stage 1 (no manifest yet)."""
  try:
    return json.loads((folder / MANIFEST).read_text())["units"]
  except (OSError, ValueError):
    return []


def _units_done(folder: Path) -> int:
  return sum(bool(u.get("done")) for u in _units(folder))


def _finished(folder: Path, units: int) -> bool:
  """All `units` of a hand group's folder are done: its worker would have nothing to do. Such a
  worker is not started: it would cost a start-up, and on 2026-12-21 (H100) an idle one aborted
  at exit after rewriting its finished dataset, failing the whole run (exit -6, rc 2)."""
  u = _units(folder)
  return len(u) == units and all(x.get("done") for x in u)


def run(cfg, preset: str, out, *, workers: int, budget_s: float | None = None, progress: bool = True,
        check_workers: int = 1) -> tuple[int, dict]:
  """Generate `cfg` into `out` with one process per hand group -> (exit code, merged summary).

  Exit code: 0 when every worker finished, 3 when one stopped at the time budget (run again to
  resume), 2 when one failed (its log's tail is printed)."""
  from tqdm import tqdm

  from trojax.data.generate import _check_config, _write_json
  from trojax.data.objects import object_set
  from trojax.hand.library import load_hand

  out = Path(out)
  if (out / MANIFEST).exists():
    raise TrojaxError(f"{out}: a single-process dataset folder; resume it without --workers, or use a "
                      f"new --out folder")
  # This process only parses hands and polls manifests: JAX's default preallocation (75% of a
  # GPU) here would leave the workers' shares unallocatable (seen on an H100, 2026-12-15).
  # Effective while nothing in this process has created an array yet.
  os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
  ids = object_set(cfg.objects)
  for h in cfg.hands:
    load_hand(h)  # a bad name fails before any process starts
  parts = groups(cfg.hands, workers)
  out.mkdir(parents=True, exist_ok=True)
  _check_config(out / "config.json", cfg)
  _check_groups(out / GROUPS, parts)
  _write_json(out / "config.json", dataclasses.asdict(cfg))
  _write_json(out / GROUPS, [list(g) for g in parts])
  t0 = time.perf_counter()
  procs, idle = [], []
  for g in parts:
    if _finished(out / folder_name(g), len(g) * len(ids)):
      idle.append(g)
      print(f"worker {folder_name(g)}: all {len(g) * len(ids)} units already done; not started")
      continue
    (out / folder_name(g)).mkdir(exist_ok=True)
    log = open(out / folder_name(g) / "generate.log", "ab")
    procs.append((g, log, subprocess.Popen(child_argv(cfg, preset, out, g, budget_s, check_workers), stdout=log,
                                           stderr=subprocess.STDOUT, env=child_env(len(parts)))))
  total = len(cfg.hands) * len(ids)
  try:
    with tqdm(total=total, desc=f"units -> {out.name} ({len(procs)} workers)", unit="unit",
              disable=not progress) as bar:
      while True:
        running = any(p.poll() is None for _, _, p in procs)
        n = sum(_units_done(out / folder_name(g)) for g in parts)
        if n != bar.n:
          bar.update(n - bar.n)
        if not running:
          break
        time.sleep(2.0)
  finally:
    _stop(procs)
    summary = _write_summary(out, parts, time.perf_counter() - t0, cfg, idle)
  rc = 0
  for g, _, p in procs:
    if p.returncode not in (0, 3):
      tail = (out / folder_name(g) / "generate.log").read_text(errors="replace").splitlines()[-15:]
      print(f"worker {folder_name(g)} failed (exit {p.returncode}); last lines of its log:\n  " +
            "\n  ".join(tail), file=sys.stderr)
      rc = 2
    elif p.returncode == 3 and rc == 0:
      rc = 3
  return rc, summary


def _stop(procs) -> None:
  """Interrupt workers still running (the parent was interrupted): SIGINT, so that each writes
  its summary on the way out (generate's finally); killed if one has not ended within 60 s."""
  for _, _, p in procs:
    if p.poll() is None:
      p.send_signal(signal.SIGINT)
  for _, log, p in procs:
    try:
      p.wait(timeout=60)
    except subprocess.TimeoutExpired:
      p.kill()
      p.wait()
    log.close()


def _write_summary(out: Path, parts, wall_s: float, cfg, idle=()) -> dict:
  """Merged worker summaries; a group that was not started (`idle`) made nothing in this call,
  whatever its summary.json says of the call that finished it."""
  from trojax.data.generate import _histograms, _write_json

  done = []
  for g in parts:
    if (f := out / folder_name(g) / "summary.json").is_file():
      s = json.loads(f.read_text())
      if g in idle:
        s = {**s, "annotations_this_run": 0, "time_s": {"stage1_s": 0.0, "stages23_s": 0.0}}
      done.append(s)
  summary = merge(done, wall_s, cfg.hands, cfg.objects)
  _write_json(out / "summary.json", summary)
  _histograms(out)
  return summary
