"""The grasp check over several devices of one host: `check_grasps(..., devices=...)`.

A batch of grasps is independent grasp by grasp, so it splits along its leading axis over a 1-D
mesh (axis "grasps"): each device runs the vmapped single-grasp function on its B/n grasps, the
model and initial data replicated on every device (P()), the grasps and the report split
(P("grasps")). The split is `jax.shard_map`, not GSPMD's propagation through `jax.jit` with
sharded inputs: MuJoCo Warp's steps are FFI custom calls, which GSPMD cannot partition (it would
gather the batch onto one device), while shard_map hands each device its own shard to run as a
whole program. Nothing communicates between devices; they run at once.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec as P

from trojax import mesh as mesh_lib
from trojax.errors import TrojaxError

AXIS = "grasps"


def check_devices(devices) -> tuple | None:
  """`devices` as check_grasps takes it -> None (the default device, no mesh) or a tuple of
  distinct jax devices: an int n picks the first n of jax.devices()."""
  if devices is None:
    return None
  every = jax.devices()
  if isinstance(devices, (bool, np.bool_)):
    raise TrojaxError(f"devices: expected None, a device count or a sequence of jax devices, got {devices!r}")
  if isinstance(devices, (int, np.integer)):
    n = int(devices)
    if n < 1 or n > len(every):
      raise TrojaxError(f"devices: asked for {n} devices, but there are {len(every)} "
                        f"({every[0].platform}); give 1 to {len(every)}")
    return tuple(every[:n])
  if isinstance(devices, (str, bytes)) or not isinstance(devices, Sequence) or len(devices) == 0:
    raise TrojaxError(f"devices: expected None, a device count or a non-empty sequence of jax "
                      f"devices, got {devices!r}")
  bad = [d for d in devices if not isinstance(d, jax.Device)]
  if bad:
    raise TrojaxError(f"devices: {bad[0]!r} is not a jax device (give members of jax.devices())")
  if len({d.id for d in devices}) != len(devices):
    raise TrojaxError(f"devices: a device appears twice in {list(devices)}")
  return tuple(devices)


def device_key(devices: tuple | None) -> tuple | None:
  """What a cached runner is keyed by: the devices' (platform, id) in mesh order."""
  return None if devices is None else tuple((d.platform, d.id) for d in devices)


def count(devices: tuple | None) -> int:
  return 1 if devices is None else len(devices)


def padded(chunk: int, devices: tuple | None) -> int:
  """chunk rounded up to a multiple of the device count, so every device gets as many grasps."""
  n = count(devices)
  return -(-chunk // n) * n


def make_mesh(devices: tuple) -> Mesh:
  return mesh_lib.make_mesh(devices, AXIS)


def split(f, devices: tuple | None, split_args: tuple[bool, ...]):
  """jax.jit of f(*args) -> pytree of (B, ...) arrays, with, over several devices, the args
  where split_args is True (and the outputs) split along their leading axis and the others
  replicated (shard_map: each device runs f on its share). devices None: jax.jit(f)."""
  if devices is None:
    return jax.jit(f)
  specs = tuple(P(AXIS) if s else P() for s in split_args)
  return jax.jit(jax.shard_map(f, mesh=make_mesh(devices), in_specs=specs, out_specs=P(AXIS),
                               check_vma=False))


def replicate(tree, devices: tuple | None):
  """tree on every device of the mesh (a model, initial data); unchanged without devices."""
  if devices is None:
    return tree
  return jax.device_put(tree, mesh_lib.replicated(make_mesh(devices)))


def put_split(tree, devices: tuple | None):
  """(B, ...) arrays split along B over the mesh (B a multiple of the device count)."""
  if devices is None:
    return tree
  return jax.device_put(tree, mesh_lib.leading_split(make_mesh(devices)))


def sharding(devices: tuple | None, batched: bool):
  """The sharding an AOT-compiled program's argument is given (None: the default device)."""
  if devices is None:
    return None
  mesh = make_mesh(devices)
  return mesh_lib.leading_split(mesh) if batched else mesh_lib.replicated(mesh)
