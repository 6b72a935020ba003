"""Progress and the run log: a tqdm bar and OUT/log.jsonl with the same numbers.

Every `log.every` steps (and at the last) one line `{"kind": "train", "step", "loss", "lr", "grad_norm",
"samples_per_s", "skipped", ...}` (loss and the stage's metrics averaged over the finite steps
since the last line; lr and grad norm of the last step), and events as their own lines
(`"kind": "eval" | "checkpoint" | "start" | "note"`). Every line carries `"elapsed_s"`, seconds
since this call's logger started, so a reader can see where the time went. Only process 0 writes.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

SHOWN = ("loss", "lr", "grad_norm", "samples_per_s")


def jsonable(x):
  """A strict-JSON value: numpy scalars and arrays to Python, non-finite floats to null, through
  dicts and lists."""
  if isinstance(x, (str, bool, type(None))):
    return x
  if isinstance(x, dict):
    return {k: jsonable(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [jsonable(v) for v in x]
  x = np.asarray(x)
  v = x.item() if x.size == 1 else x.tolist()
  return None if isinstance(v, float) and not math.isfinite(v) else v


class Logger:
  def __init__(self, out, *, total: int, start: int, global_batch: int, every: int,
               progress: bool, enabled: bool = True):
    self.enabled, self.every, self.global_batch, self.total = enabled, every, global_batch, total
    self.path = Path(out) / "log.jsonl"
    self._sums: dict[str, float] = {}
    self._finite = 0
    self._t, self._since = time.perf_counter(), 0
    self._t0 = self._t
    self.bar = None
    if enabled and progress:
      from tqdm.auto import tqdm
      self.bar = tqdm(total=total, initial=start, desc="train", dynamic_ncols=True)

  def _write(self, record: dict) -> None:
    if self.enabled:
      record["elapsed_s"] = round(time.perf_counter() - self._t0, 3)
      with open(self.path, "a") as f:
        f.write(json.dumps(record) + "\n")

  def event(self, kind: str, **fields) -> None:
    self._write({"kind": kind, **{k: jsonable(v) for k, v in fields.items()}})
    if self.bar is not None and kind in ("eval", "note"):
      self.bar.write(f"[{kind}] " + " ".join(f"{k}={v}" for k, v in fields.items()))

  def step(self, step: int, metrics: dict) -> dict | None:
    """Metrics (host numpy) of 0-based step `step`; -> the logged record on a log step."""
    self._since += 1
    if self.bar is not None:
      self.bar.update(1)
    if bool(metrics["ok"]):
      self._finite += 1
      for k, v in metrics.items():
        if k not in ("ok", "skipped", "bad_run", "lr", "grad_norm"):
          self._sums[k] = self._sums.get(k, 0.0) + float(v)
    if (step + 1) % self.every and step + 1 != self.total:
      return None
    now = time.perf_counter()
    record = {"kind": "train", "step": step + 1,
              **{k: v / max(self._finite, 1) for k, v in self._sums.items()},
              "lr": jsonable(metrics["lr"]), "grad_norm": jsonable(metrics["grad_norm"]),
              "samples_per_s": self._since * self.global_batch / max(now - self._t, 1e-9),
              "skipped": int(metrics["skipped"])}
    if not self._finite:
      record["loss"] = None
    self._write(record)
    if self.bar is not None:
      self.bar.set_postfix({k: (f"{record[k]:.3g}" if record.get(k) is not None else "nan")
                            for k in SHOWN}, refresh=False)
    self._sums, self._finite, self._t, self._since = {}, 0, now, 0
    return record

  def close(self) -> None:
    if self.bar is not None:
      self.bar.close()
