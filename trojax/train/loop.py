"""`train(cfg, out)`: the training run as a list of stages.

  mesh  -> start state (fresh, --init, or --resume)  -> batch source at its position
  -> for each step: batch onto the mesh, compiled step, metrics (one step behind, so the host
     never waits on the device), log, checkpoint, evaluate
  -> final checkpoint and evaluation.

Resuming restores parameters, optimiser state, step, skip counters, key and data position, so n
steps, a checkpoint and m more give the same bits as n + m steps in one go (same devices). The
per-step randomness is `fold_in(key, step)`, never a carried split.
"""

from __future__ import annotations

import dataclasses
import datetime
import time
from pathlib import Path

import jax

from trojax.errors import TrojaxError
from trojax.model import params as model_params
from trojax.model.params import Params
from trojax.train import checkpoint, config as config_lib, data, evaluate, log, shard, step as step_lib

# Fields a resumed run must share with its checkpoint (everything that changes the numbers).
RESUME_FIXED = ("preset", "stage", "batch_per_device", "seed", "dtype", "decay", "optim", "data")
RESUME_FREE = ("data.prefetch",)


@dataclasses.dataclass
class TrainResult:
  params: Params  # host (numpy) copy of the final parameters
  step: int  # steps taken in all
  skipped: int  # non-finite steps skipped in all
  losses: list  # loss of every step this call ran (None where skipped)
  checkpoint: Path | None  # the last checkpoint written
  out: Path


def _saveable(state: step_lib.TrainState) -> step_lib.TrainState:
  return state._replace(key=jax.random.key_data(state.key))


def _template(cfg, model_cfg):
  """ShapeDtypeStructs of the saveable state (key as its uint32 data)."""
  def build(k):
    return _saveable(step_lib.init_state(model_params.init(model_cfg, key=k), cfg.stage, k))
  return jax.eval_shape(build, jax.random.key(0))


def _check_resumable(cfg, meta: dict, where) -> None:
  if meta.get("kind") != "train":
    raise TrojaxError(f"--resume {where}: a parameters-only checkpoint (exported) cannot resume "
                      f"training; pass it as --init instead")
  saved = config_lib.from_dict(config_lib.TrainConfig, meta["train_config"])
  diffs = [n for n in config_lib.field_names(config_lib.TrainConfig)
           if n.split(".")[0] in RESUME_FIXED and n not in RESUME_FREE
           and config_lib.get(saved, n) != config_lib.get(cfg, n)]
  if diffs:
    said = ", ".join(f"{n}: {config_lib.get(saved, n)!r} there, {config_lib.get(cfg, n)!r} here"
                     for n in diffs)
    raise TrojaxError(f"--resume {where}: the checkpoint was written with another config ({said}); "
                      f"resume with the same settings or start a new --out")
  if checkpoint.model_config(meta, where) != cfg.model_config():
    raise TrojaxError(f"--resume {where}: model preset {cfg.preset!r} has changed since the "
                      f"checkpoint was written; load it with trojax.load_checkpoint instead")


def _resume(cfg, path):
  ckpt, meta, arrays = checkpoint.read(path)
  _check_resumable(cfg, meta, ckpt)
  host = checkpoint.unflatten(_template(cfg, cfg.model_config()), arrays, str(ckpt))
  state = host._replace(key=jax.random.wrap_key_data(host.key))
  return state, meta["data_position"], int(meta["step"]), meta


def _fresh(cfg):
  model_cfg = cfg.model_config()
  k_init, k_train = jax.random.split(jax.random.key(cfg.seed))
  if cfg.init is None:
    params = model_params.init(model_cfg, key=k_init)
  else:
    ckpt, meta, arrays = checkpoint.read(cfg.init)
    params = checkpoint.params_from(meta, arrays, ckpt, config=model_cfg)
  return step_lib.init_state(params, cfg.stage, k_train)


def start_state(cfg, out: Path, resume):
  """-> (state on the host, data position or None, first step, checkpoint manifest or None)."""
  ckdir = out / "checkpoints"
  if resume:
    return _resume(cfg, ckdir if resume is True else resume)
  if checkpoint.latest(ckdir) is not None:
    raise TrojaxError(f"{ckdir} already holds checkpoints: pass --resume to continue that run, "
                      f"or choose another --out")
  return _fresh(cfg), None, 0, None


class _Run:
  """Host-side bookkeeping of one call: metrics, stop rule, checkpoints, evaluation."""

  def __init__(self, cfg, out: Path, mesh, start: int, evaluator):
    self.cfg, self.out, self.mesh = cfg, out, mesh
    self.lead = jax.process_index() == 0
    self.global_batch = cfg.batch_per_device * mesh.size
    self.logger = log.Logger(out, total=cfg.steps, start=start, global_batch=self.global_batch,
                             every=cfg.log.every, progress=cfg.log.progress, enabled=self.lead)
    self.evaluator = evaluator
    self.losses, self.skipped = [], 0
    self.last_checkpoint = checkpoint.latest(out / "checkpoints")  # a resumed run's

  def record(self, s: int, metrics) -> None:
    m = shard.to_host(metrics)
    ok = bool(m["ok"])
    self.losses.append(float(m["loss"]) if ok else None)
    self.skipped = int(m["skipped"])
    self.logger.step(s, m)
    if not ok:
      self.logger.event("note", step=s + 1, message="non-finite loss or gradient: step skipped",
                        skipped=self.skipped)
    if int(m["bad_run"]) > self.cfg.max_bad_steps:
      raise TrojaxError(f"training stopped at step {s + 1}: {int(m['bad_run'])} consecutive steps "
                        f"had a non-finite loss or gradient (max_bad_steps = "
                        f"{self.cfg.max_bad_steps}); none was applied. Check the data near "
                        f"this point and the learning rate; the last checkpoint is "
                        f"{self.last_checkpoint or 'none'}")

  def save(self, state, s: int, position: dict) -> None:
    arrays = checkpoint.flatten(shard.to_host(_saveable(state)))
    if not self.lead:
      return
    meta = {"kind": "train", "step": s + 1, "stage": self.cfg.stage,
            "train_config": config_lib.to_dict(self.cfg),
            "model_config": config_lib.to_dict(state.params.config), "data_position": position,
            "skipped": self.skipped, "devices": self.mesh.size, "processes": jax.process_count(),
            "global_batch": self.global_batch,
            "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
    self.last_checkpoint = checkpoint.save(self.out / "checkpoints", arrays, meta,
                                           keep=self.cfg.checkpoint.keep)
    self.logger.event("checkpoint", step=s + 1, path=str(self.last_checkpoint))

  def evaluate(self, state, s: int) -> None:
    if self.evaluator is None or not self.lead:
      return
    t = time.monotonic()
    result = self.evaluator(state.params, s + 1)
    self.logger.event("eval", step=s + 1, **result, eval_s=round(time.monotonic() - t, 3))


def _due(every: int, s: int, last: int) -> bool:
  return every > 0 and ((s + 1) % every == 0 or s + 1 == last)


def _note_start(run: _Run, cfg, state, start: int, meta) -> None:
  counts = state.params.num_parameters()
  run.logger.event("start", step=start, stage=cfg.stage, preset=cfg.preset, devices=run.mesh.size,
                   processes=jax.process_count(), global_batch=run.global_batch,
                   denoiser_parameters=counts["denoiser"], vqvae_parameters=counts["vqvae"],
                   config=config_lib.to_dict(cfg))
  if meta is not None and meta.get("devices") != run.mesh.size:
    run.logger.event("note", message=f"resumed on {run.mesh.size} devices, written on "
                     f"{meta.get('devices')}: the global batch changed")
  if cfg.stage == "diffusion" and cfg.init is None and meta is None:
    run.logger.event("note", message="diffusion stage without --init: the frozen VQ-VAE is "
                     "untrained (random tokens); run --stage vqvae first and pass its checkpoint")


def _steps(run: _Run, feed, state, start: int, stop=None):
  """The step loop; metrics are read one step late, except where a checkpoint or an
  evaluation needs the state of that very step. -> the final state."""
  cfg, mesh = run.cfg, run.mesh
  step_fn = step_lib.compiled(cfg.stage, cfg.adamw(), mesh)
  rows = cfg.batch_per_device * shard.local_devices(mesh)
  pending, t0 = None, time.monotonic()
  timed_out = lambda: cfg.time_limit_s > 0 and time.monotonic() - t0 > cfg.time_limit_s
  over = lambda: timed_out() or (stop is not None and bool(stop()))
  for s in range(start, cfg.steps):
    batch = feed.next_batch()
    data.check_batch(batch, rows)
    state, metrics = step_fn(state, shard.put_batch(mesh, batch))
    if pending is not None:
      run.record(*pending)
    pending = (s, metrics)
    ckpt_due, eval_due = _due(cfg.checkpoint.every, s, cfg.steps), _due(cfg.eval.every, s, cfg.steps)
    # The budget ends a call as the last step would; `--resume` picks up from its checkpoint.
    out_of_time = over()
    eval_due = eval_due or (out_of_time and cfg.eval.every > 0)
    # Every evaluated state is also saved, first: an evaluation is the longest host step, one
    # killed in it lost 6,000 steps (2026-12-21, H100), and the best checkpoint must be on disk.
    ckpt_due = ckpt_due or out_of_time or eval_due
    if ckpt_due:
      run.record(*pending)
      pending = None
      run.save(state, s, feed.position())
      if eval_due:
        run.evaluate(state, s)
      if eval_due and not out_of_time and s + 1 < cfg.steps and over():
        # This very evaluation spent the budget (a first one compiles its scenes): stop here
        # rather than train one more step only to evaluate again.
        out_of_time = True
    if out_of_time:
      why = f"time limit of {cfg.time_limit_s:g} s reached" if timed_out() else "the caller's stop rule"
      run.logger.event("note", step=s + 1, message=f"{why}: stopped at step {s + 1} of {cfg.steps}; "
                       "--resume continues")
      break
  if pending is not None:
    run.record(*pending)
  return state


def train(cfg, out, *, resume=False, source=None, evaluator=None, devices=None, stop=None) -> TrainResult:
  """Runs `cfg` into folder `out`; `resume` is True (the latest checkpoint in out) or a path.
  `source` replaces the configured batch source, `evaluator` the configured evaluation hook,
  `devices` the mesh's devices (default: all). `stop()`, checked after every step, ends the call
  as time_limit_s does (checkpoint, evaluation if configured); single-host runs only."""
  shard.initialize_distributed()
  if (cfg.time_limit_s > 0 or stop is not None) and jax.process_count() > 1:
    # Each host's clock would stop it at a different step and leave the others in a collective.
    raise TrojaxError("time_limit_s (or a stop rule): single-host runs only; set --steps for a "
                      "multi-host run")
  out = Path(out)
  out.mkdir(parents=True, exist_ok=True)
  mesh = shard.make_mesh(devices)
  if source is None:
    source = data.open_source(cfg, global_batch=cfg.batch_per_device * mesh.size,
                              process_index=jax.process_index(), process_count=jax.process_count())
  host_state, position, start, meta = start_state(cfg, out, resume)
  if position is not None:
    source.restore(position)
  feed = data.Prefetch(source, cfg.data.prefetch) if cfg.data.prefetch > 0 else source
  run = _Run(cfg, out, mesh, start, evaluate.make(cfg) if evaluator is None else evaluator)
  state = shard.put_replicated(mesh, host_state)
  _note_start(run, cfg, state, start, meta)
  if run.lead and getattr(source, "note", None):  # e.g. what the dataset's split left to train on
    run.logger.event("note", message=source.note)
  if run.lead and hasattr(run.evaluator, "start_warm"):  # its compiles overlap the first steps
    run.evaluator.start_warm(evaluate._local(state.params))
  try:
    state = _steps(run, feed, state, start, stop)
  finally:
    run.logger.close()
    if isinstance(feed, data.Prefetch):
      feed.close()
  host = shard.to_host(_saveable(state))
  return TrainResult(host.params, int(host.step), int(host.skipped), run.losses, run.last_checkpoint, out)
