"""One-axis device meshes, shared by the training step (axis "batch", trojax.train.shard) and the
grasp check over several devices (axis "grasps", trojax.sim.devices).

Both split a batch along its leading axis and replicate everything else; only the axis name
differs. Kept outside both packages so that importing the check does not load the training loop.
"""

from __future__ import annotations

import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P


def make_mesh(devices, axis: str) -> Mesh:
  """A 1-D mesh named `axis` over `devices` in the order given."""
  return Mesh(np.asarray(list(devices), dtype=object), (axis,))


def replicated(mesh: Mesh) -> NamedSharding:
  """Every device holds the whole array (parameters, a model, initial data)."""
  return NamedSharding(mesh, P())


def leading_split(mesh: Mesh) -> NamedSharding:
  """(B, ...) arrays split along B over the mesh's one axis."""
  return NamedSharding(mesh, P(*mesh.axis_names))
