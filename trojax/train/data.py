"""What training reads: the batch protocol, the source for a config, and host-side prefetch.

A batch is a dict of numpy arrays, this process's rows of the global batch (B rows; G = 25
padded graph links, N_o / N_e cloud points):
  object_points (B,N_o,3) float32  world metres, the target object's surface
  env_points    (B,N_e,3) float32  world metres, environment and obstacles
  T_world_link  (B,G,4,4) float32  target pose of every graph link (identity on padding)
  bps (B,G,124), centroid (B,G,3), radius (B,G), pos (B,G,7), kin (B,G,8) float32, mask (B,G) bool
                                   the hand's graph-link features (trojax.hand.features)
The step turns these into the diffusion loss's inputs on the device (patches, frozen VQ-VAE
tokens, object-normalised link vectors), so a source only reads or generates geometry.

A source (`BatchSource`) yields batches in a fixed order and reports a JSON-able position; a
checkpoint stores the position after the last batch trained on and `restore` continues from it.
`--data DIR` reads issue 5's dataset: `trojax.data.load(DIR).batches(...)` (trojax.data.source;
example j of the stream a pure function of (data.seed, j)); without it training uses the synthetic
geometric source (`trojax.train.synthetic`).
"""

from __future__ import annotations

import queue
import threading
from typing import Protocol

import numpy as np

from trojax.errors import TrojaxError

LINK_FIELDS = ("bps", "centroid", "radius", "pos", "kin", "mask")
FIELDS = ("object_points", "env_points", "T_world_link") + LINK_FIELDS


class BatchSource(Protocol):
  def next_batch(self) -> dict[str, np.ndarray]:
    """This process's rows of the next global batch."""

  def position(self) -> dict:
    """JSON-able position after the last batch returned."""

  def restore(self, position: dict) -> None:
    """Continue as if the batches up to `position` had been returned."""

  # Optional: `note`, a line the training log records at the start (open_source's dataset source
  # carries describe_split's).


def check_batch(batch: dict, rows: int) -> None:
  """Every field present with `rows` rows; a clear error names a source that breaks the protocol."""
  missing = [f for f in FIELDS if f not in batch]
  if missing:
    raise TrojaxError(f"batch source: batch lacks fields {missing} (see trojax.train.data)")
  bad = {f: np.shape(batch[f]) for f in FIELDS if np.shape(batch[f])[:1] != (rows,)}
  if bad:
    raise TrojaxError(f"batch source: expected {rows} rows in every field, got shapes {bad}")


def open_source(cfg, *, global_batch: int, process_index: int = 0, process_count: int = 1) -> BatchSource:
  """The source a TrainConfig asks for: `data.dir` (issue 5's dataset) or the synthetic one."""
  if cfg.data.dir is not None:
    from trojax.scene.scene import NUM_ENV_POINTS, NUM_OBJECT_POINTS

    if (cfg.data.object_points, cfg.data.env_points) != (NUM_OBJECT_POINTS, NUM_ENV_POINTS):
      raise TrojaxError(f"--data {cfg.data.dir}: the dataset's clouds have {NUM_OBJECT_POINTS} "
                        f"object and {NUM_ENV_POINTS} env points; data.object_points / "
                        f"data.env_points ask for {cfg.data.object_points} / {cfg.data.env_points}")
    train, held = split(cfg)  # its errors name the folder
    try:
      source = train.batches(global_batch=global_batch, process_index=process_index,
                             process_count=process_count, seed=cfg.data.seed)
    except TrojaxError as e:
      raise TrojaxError(f"--data {cfg.data.dir}: {e}") from None
    source.note = describe_split(train, held)  # the split read here, logged by the loop
    return source
  from trojax.train.synthetic import SyntheticSource
  return SyntheticSource(cfg.data, global_batch=global_batch, process_index=process_index,
                         process_count=process_count)


def split(cfg):
  """(train, held_out) views of the dataset `cfg.data.dir` by target object (data.held_out ids,
  else the hash rule with data.held_out_fraction); training never sees a held-out object."""
  from trojax import data as dataset

  try:
    ds = dataset.load(cfg.data.dir, partial=True)  # a generation still under way: its finished shards
  except TrojaxError as e:
    raise TrojaxError(f"--data {cfg.data.dir}: {e}") from None
  if len(ds) == 0:
    raise TrojaxError(f"--data {cfg.data.dir}: no annotations yet (no scene of it has passed its "
                      f"checks; its summary.json says where the grasps went)")
  train, held = ds.split(cfg.data.held_out or None, fraction=cfg.data.held_out_fraction)
  if len(train) == 0:
    raise TrojaxError(f"--data {cfg.data.dir}: every annotation is held out; lower "
                      f"data.held_out_fraction or name fewer data.held_out objects")
  return train, held


def describe_split(train, held) -> str:
  """One line on a (train, held_out) split: annotations and objects on each side, the training
  hands, and the held-out hands that have no training rows. The hash rule holds out objects, not
  a share of the rows: on five objects it once held out the one object with all four hands'
  rows, 33 of 60 annotations, and left two hands out of training (docs/BENCHMARKS.md,
  2026-12-21)."""
  n, m = len(train), len(held)
  seen = sorted({h for h, _ in train.hands})
  unseen = sorted({h for h, _ in held.hands} - set(seen))
  line = (f"data split: {n} training annotations on {len(train.objects)} objects, {m} held out "
          f"({m / max(n + m, 1):.0%}) on {len(held.objects)}; training hands {', '.join(seen)}")
  if unseen:
    line += f"; held out only, never trained on: {', '.join(unseen)}"
  return line


class Prefetch:
  """Runs a source `depth` batches ahead on a daemon thread; positions follow the consumer.

  The thread records the source's position right after each batch it makes, and `position()`
  answers the one of the last batch handed out, so a checkpoint never skips prefetched batches.
  """

  def __init__(self, source: BatchSource, depth: int):
    self.source, self.depth = source, depth
    self._position = source.position()
    self._queue: queue.Queue | None = None
    self._stop = threading.Event()
    self._thread: threading.Thread | None = None

  def _put(self, item) -> None:
    while not self._stop.is_set():
      try:
        self._queue.put(item, timeout=0.1)
        return
      except queue.Full:
        pass

  def _run(self):
    try:
      while not self._stop.is_set():
        self._put((self.source.next_batch(), self.source.position()))
    except BaseException as e:  # surfaced to the consumer
      self._put(e)

  def next_batch(self) -> dict[str, np.ndarray]:
    if self._thread is None:
      self._queue = queue.Queue(maxsize=self.depth)
      self._thread = threading.Thread(target=self._run, daemon=True, name="trojax-prefetch")
      self._thread.start()
    item = self._queue.get()
    if isinstance(item, BaseException):
      raise item
    batch, self._position = item
    return batch

  def position(self) -> dict:
    return self._position

  def restore(self, position: dict) -> None:
    if self._thread is not None:
      raise TrojaxError("Prefetch.restore: restore before the first batch")
    self.source.restore(position)
    self._position = self.source.position()

  def close(self) -> None:
    self._stop.set()
    if self._thread is not None:
      self._thread.join(timeout=5.0)
