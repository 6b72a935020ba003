"""Data parallelism through `jax.sharding`: one mesh axis 'batch' over every device of every host.

Parameters and optimiser state are replicated (`P()`); a batch is split along its leading axis
(`P('batch')`). The step is one SPMD program: XLA inserts the gradient all-reduce where the
batch mean needs it; nothing here communicates by hand. Several hosts join through
`jax.distributed.initialize` (`initialize_distributed`), after which `jax.devices()` lists every
host's devices and each process feeds its own rows of the global batch
(`jax.make_array_from_process_local_data`).
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh

from trojax import mesh as mesh_lib

AXIS = "batch"


def initialize_distributed() -> bool:
  """`jax.distributed.initialize` when the environment describes a multi-process job.

  JAX_COORDINATOR_ADDRESS (host:port) with JAX_NUM_PROCESSES and JAX_PROCESS_ID, or a SLURM /
  Open MPI job of more than one task (JAX detects those itself). Must run before any other JAX
  call; returns whether this is a multi-process run.
  """
  env = os.environ
  if jax.distributed.is_initialized():
    return True
  kwargs = {}
  if "JAX_COORDINATOR_ADDRESS" in env:
    for name, arg in (("JAX_NUM_PROCESSES", "num_processes"), ("JAX_PROCESS_ID", "process_id")):
      if name in env:
        kwargs[arg] = int(env[name])
  elif max(int(env.get("SLURM_NTASKS", "1")), int(env.get("OMPI_COMM_WORLD_SIZE", "1"))) <= 1:
    return False
  jax.distributed.initialize(**kwargs)
  return True


def make_mesh(devices=None) -> Mesh:
  """A 1-D mesh over `devices` (default: all devices of all processes)."""
  return mesh_lib.make_mesh(jax.devices() if devices is None else devices, AXIS)


replicated = mesh_lib.replicated
batch_sharding = mesh_lib.leading_split


def local_devices(mesh: Mesh) -> int:
  """Mesh devices that belong to this process."""
  return sum(d.process_index == jax.process_index() for d in mesh.devices.flat)


def put_batch(mesh: Mesh, local: dict) -> dict:
  """This process's rows (numpy) -> global arrays split along 'batch'."""
  sharding = batch_sharding(mesh)
  return {k: jax.make_array_from_process_local_data(sharding, v) for k, v in local.items()}


def put_replicated(mesh: Mesh, tree):
  return jax.device_put(tree, replicated(mesh))


def to_host(tree):
  """Replicated device arrays -> numpy (this process's copy; works across hosts)."""
  def one(x):
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
      x = x.addressable_data(0)
    return np.asarray(x)

  return jax.tree.map(one, tree)
