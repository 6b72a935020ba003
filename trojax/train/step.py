"""One training step: the stage's loss on a batch, AdamW, and the skip of a non-finite step.

Stages (supplementary C): `vqvae` trains the object and environment patch encoders on the
batch's clouds (chamfer + codebook + commitment, `trojax.model.vqvae`); `diffusion` trains the
denoiser with the VQ-VAE frozen (`trojax.model.diffusion.loss`, N_t = 5 timesteps per graph).
Both build their inputs from the raw batch (`trojax.train.data`) inside the compiled step:
object frame, patches, tokens and object-normalised link vectors.

Mixed precision as the recipe asks: parameters and optimiser moments are float32 (the master
copy); the denoiser casts matmul inputs to its `dtype` (bfloat16 for the GPU presets) and keeps
layer norms, softmax, the loss and every reduction in float32 (`trojax.model.nn`), so gradients
arrive in float32 and no loss scaling is needed (bfloat16 has float32's exponent range).

A step whose loss or gradient norm is not finite is not applied: parameters and optimiser state
(its step count included, so the schedule does not advance) stay as they were; the state counts
skipped steps and the current run of them.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from trojax import optim
from trojax.model import diffusion, graph, patches as patches_lib, representation, vqvae
from trojax.model.params import Params


class TrainState(NamedTuple):
  """Everything a step changes; replicated over the mesh."""

  params: Params  # float32 master parameters, both parts
  opt: optim.AdamWState  # over the stage's trainable part
  step: jax.Array  # () int32, steps taken (applied or skipped)
  skipped: jax.Array  # () int32, non-finite steps skipped in all
  bad_run: jax.Array  # () int32, consecutive skipped steps up to now
  key: jax.Array  # typed PRNG key; step s draws from fold_in(key, s)


def trainable(params: Params, stage: str) -> dict:
  return params.vqvae if stage == "vqvae" else params.denoiser


def with_trainable(params: Params, stage: str, sub: dict) -> Params:
  return Params(params.config, sub, params.denoiser) if stage == "vqvae" else \
      Params(params.config, params.vqvae, sub)


def init_state(params: Params, stage: str, key) -> TrainState:
  zero = lambda: jnp.zeros((), jnp.int32)  # distinct buffers: the state is donated
  return TrainState(params, optim.init(trainable(params, stage)), zero(), zero(), zero(), key)


def _links(batch) -> graph.LinkInputs:
  return graph.LinkInputs(batch["bps"], batch["centroid"], batch["radius"], batch["pos"],
                          batch["kin"], batch["mask"])


def diffusion_loss(denoiser_p: dict, params: Params, batch: dict, key):
  """The denoiser's loss on a raw batch, VQ-VAE frozen -> (loss, metrics)."""
  cfg = params.config
  encode = lambda o, e: graph.encode_scene(params.vqvae, cfg.patches, o, e)
  scene, frame = jax.vmap(encode)(batch["object_points"], batch["env_points"])
  x0 = jax.vmap(representation.encode)(batch["T_world_link"], frame)
  return diffusion.loss(denoiser_p, cfg, diffusion.TrainBatch(x0, _links(batch), scene, frame.scale),
                        key=key)


def _local_patches(points_Nx3, frame, num: int, k: int):
  return patches_lib.patches((points_Nx3 - frame.centre[None]) / frame.scale, num, k).local


def vqvae_loss(vq_p: dict, params: Params, batch: dict, key):
  """Both patch encoders' losses on the batch's clouds (object-normalised, as the denoiser sees
  them) -> (sum, metrics). `key` is unused: the VQ-VAE draws nothing."""
  del key
  cfg = params.config
  pc = cfg.patches

  def one(o, e):
    frame = representation.object_frame(o)
    return _local_patches(o, frame, pc.num_object, pc.object_k), \
        _local_patches(e, frame, pc.num_env, pc.env_k)

  obj_BxPxkx3, env_BxExkx3 = jax.vmap(one)(batch["object_points"], batch["env_points"])
  flat = lambda x: x.reshape((-1,) + x.shape[2:])
  lo, mo = vqvae.loss(vq_p["object"], cfg.object_vq, flat(obj_BxPxkx3))
  le, me = vqvae.loss(vq_p["env"], cfg.env_vq, flat(env_BxExkx3))
  return lo + le, {"chamfer_object": mo["chamfer"], "chamfer_env": me["chamfer"],
                   "codes_object": mo["codes_used"], "codes_env": me["codes_used"]}


LOSSES = {"diffusion": diffusion_loss, "vqvae": vqvae_loss}


def train_step(stage: str, opt_cfg: optim.AdamWConfig, state: TrainState, batch: dict):
  """-> (new state, metrics). Pure; `compiled` jits it over a mesh."""
  key = jax.random.fold_in(state.key, state.step)
  sub = trainable(state.params, stage)
  (loss, metrics), grads = jax.value_and_grad(LOSSES[stage], has_aux=True)(sub, state.params, batch, key)
  new_sub, new_opt, info = optim.update(opt_cfg, grads, state.opt, sub)
  ok = jnp.isfinite(loss) & jnp.isfinite(info["grad_norm"])
  # jnp.where, not a cond: both branches exist already, and NaNs in the unchosen one are dropped.
  keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, old)
  bad_run = jnp.where(ok, 0, state.bad_run + 1).astype(jnp.int32)
  new_state = TrainState(with_trainable(state.params, stage, keep(new_sub, sub)), keep(new_opt, state.opt),
                         state.step + 1, state.skipped + (~ok).astype(jnp.int32), bad_run, state.key)
  return new_state, {**metrics, "loss": loss, "lr": info["lr"], "grad_norm": info["grad_norm"],
                     "ok": ok, "skipped": new_state.skipped, "bad_run": bad_run}


@functools.lru_cache(maxsize=8)
def compiled(stage: str, opt_cfg: optim.AdamWConfig, mesh):
  """The jitted step for a mesh: state replicated, batch split along 'batch', state donated.
  Cached, so runs in one process (tests, resume) share one compilation per shape."""
  from trojax.train import shard

  rep, rows = shard.replicated(mesh), shard.batch_sharding(mesh)
  return jax.jit(functools.partial(train_step, stage, opt_cfg), in_shardings=(rep, rows),
                 out_shardings=(rep, rep), donate_argnums=(0,))
