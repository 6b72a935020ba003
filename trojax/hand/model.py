"""The device-side hand: a frozen pytree built once from a HandDescription, and its kinematics.

Counts, names and topology are static (hashable tuples, part of the jit cache key); the numbers are
numpy float64 arrays that jax converts on use (float32 unless x64 is enabled). A hand is a floating
wrist: `T_world_root` places the root link, `q` (J,) holds the actuated joints in `joint_names`
order; mimic joints are expanded from their (transitively resolved) actuated source.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from trojax import se3
from trojax.errors import TrojaxError
from trojax.hand.description import HandDescription

FIXED, REVOLUTE, PRISMATIC = 0, 1, 2
_KIND = {"fixed": FIXED, "revolute": REVOLUTE, "continuous": REVOLUTE, "prismatic": PRISMATIC}


@dataclasses.dataclass(frozen=True)
class HandModel:
  """Kinematic tree of L links (root first, parents before children) driven by J actuated joints."""

  name: str
  link_names: tuple[str, ...]  # (L,) every link, fingertip frames included
  joint_names: tuple[str, ...]  # (J,) actuated joints, in q order
  parent: tuple[int, ...]  # (L,) parent link index, -1 for the root
  kind: tuple[int, ...]  # (L,) FIXED, REVOLUTE or PRISMATIC: the joint moving link i
  source: tuple[int, ...]  # (L,) index into q driving link i's joint, -1 when fixed
  has_post: tuple[bool, ...]  # (L,) whether link i has a non-identity post transform (MJCF anchors)
  origin: np.ndarray  # (L,4,4) T_parent_joint
  post: np.ndarray  # (L,4,4) T_joint_link
  axis: np.ndarray  # (L,3) unit joint axis in the joint frame
  multiplier: np.ndarray  # (L,) joint value = multiplier * q[source] + offset
  offset: np.ndarray  # (L,)
  lower: np.ndarray  # (J,)
  upper: np.ndarray  # (J,)
  rest: np.ndarray  # (J,) open rest pose
  T_root_palm: np.ndarray  # (4,4) canonical palm frame in the root link frame
  features: object = None  # LinkFeatures of the graph links (features.py), attached by load_hand

  @property
  def num_links(self) -> int:
    return len(self.link_names)

  @property
  def num_joints(self) -> int:
    return len(self.joint_names)

  def ancestors(self) -> np.ndarray:
    """(L,L) bool, [k, i] True when link k is link i or one of its ancestors."""
    A = np.eye(self.num_links, dtype=bool)
    for i in range(self.num_links):
      k = self.parent[i]
      while k >= 0:
        A[k, i] = True
        k = self.parent[k]
    return A

  def chain_base(self, i: int) -> int:
    """The ancestor of link i that hangs directly from the root (i itself when it does; 0 for the
    root): the link a finger's chain starts from, fixed or moving."""
    while i > 0 and self.parent[i] > 0:
      i = self.parent[i]
    return i


jax.tree_util.register_dataclass(
    HandModel,
    data_fields=["origin", "post", "axis", "multiplier", "offset", "lower", "upper", "rest",
                 "T_root_palm", "features"],
    meta_fields=["name", "link_names", "joint_names", "parent", "kind", "source", "has_post"],
)


def _resolve_mimic(desc: HandDescription) -> dict[str, tuple[str, float, float]]:
  """joint -> (actuated source, multiplier, offset), following mimic chains to their end."""
  joints = {j.name: j for j in desc.joints}
  out = {}
  for j in desc.joints:
    name, mult, off, seen = j.name, 1.0, 0.0, set()
    while joints[name].mimic is not None:
      if name in seen:
        raise TrojaxError(f"{desc.source or desc.name}: mimic joints form a cycle through {name!r}")
      seen.add(name)
      m = joints[name].mimic
      if m.source not in joints:
        raise TrojaxError(f"{desc.source or desc.name}: joint {name!r} mimics unknown joint {m.source!r}")
      # value = mult * (m.mult * src + m.off) + off
      mult, off, name = mult * m.multiplier, mult * m.offset + off, m.source
    out[j.name] = (name, mult, off)
  return out


def build_hand(desc: HandDescription, *, rest: dict[str, float] | None = None,
               T_root_palm: np.ndarray | None = None) -> HandModel:
  """HandDescription -> HandModel. `rest` defaults to the value nearest 0 within each joint's limits."""
  joint_names = desc.actuated
  jidx = {n: i for i, n in enumerate(joint_names)}
  lidx = {n: i for i, n in enumerate(desc.links)}
  mimic = _resolve_mimic(desc)
  L = len(desc.links)
  origin, post = np.tile(np.eye(4), (L, 1, 1)), np.tile(np.eye(4), (L, 1, 1))
  axis, mult, off = np.zeros((L, 3)), np.zeros(L), np.zeros(L)
  axis[:, 0] = 1.0
  parent, kind, source = [-1] * L, [FIXED] * L, [-1] * L
  for j in desc.joints:
    i = lidx[j.child]
    parent[i], kind[i] = lidx[j.parent], _KIND[j.type]
    origin[i], post[i], axis[i] = j.origin, j.post, j.axis
    if kind[i] != FIXED:
      src, mult[i], off[i] = mimic[j.name]
      source[i] = jidx[src]
  lower = np.array([desc.joint(n).lower for n in joint_names], dtype=np.float64)
  upper = np.array([desc.joint(n).upper for n in joint_names], dtype=np.float64)
  rest_q = np.clip(0.0, lower, upper)
  for n, v in (rest or {}).items():
    if n not in jidx:
      raise TrojaxError(f"hand {desc.name!r}: rest pose names unknown joint {n!r}")
    rest_q[jidx[n]] = np.clip(v, lower[jidx[n]], upper[jidx[n]])
  has_post = tuple(bool(not np.allclose(p, np.eye(4))) for p in post)
  return HandModel(desc.name, tuple(desc.links), joint_names, tuple(parent), tuple(kind),
                   tuple(source), has_post, origin, post, axis, mult, off, lower, upper, rest_q,
                   np.eye(4) if T_root_palm is None else np.asarray(T_root_palm, dtype=np.float64))


def joint_values(hand: HandModel, q):
  """(J,) actuated values -> (L,) the value of the joint moving each link (0 where fixed)."""
  q_ext = jnp.concatenate([q, jnp.zeros((1,), q.dtype)])
  src = np.asarray(hand.source)  # -1 picks the appended zero
  return jnp.asarray(hand.multiplier, q.dtype) * q_ext[src] + jnp.asarray(hand.offset, q.dtype) * (src >= 0)


def _local_transforms(hand: HandModel, values):
  """(L,) joint values -> (L,4,4) T_parent_link = origin @ motion @ post, all links at once."""
  dtype = values.dtype
  axis = jnp.asarray(hand.axis, dtype)
  kind = np.asarray(hand.kind)
  # A fixed link gets angle 0 and shift 0, i.e. the identity motion (Rodrigues needs no unit axis
  # at angle 0), so one vectorised formula covers every kind.
  R = jax.vmap(se3.rot_axis_angle)(axis, values * (kind == REVOLUTE))
  t = axis * (values * (kind == PRISMATIC))[:, None]
  motion = jax.vmap(se3.make)(R, t)
  origin, post = jnp.asarray(hand.origin, dtype), jnp.asarray(hand.post, dtype)
  return _compose(_compose(origin, motion), post)


def _compose(A, B):
  """(...,4,4) @ (...,4,4) as a broadcast product and sum: tiny matrices, so an elementwise
  fusion beats a batched GEMM call per tree level on the GPU."""
  return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def _levels(hand: HandModel) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
  """Links grouped by depth: per level the link indices and each one's parent's position in the
  previous level, and where each link ends up in the concatenation of all levels."""
  depth = np.zeros(hand.num_links, int)
  for i in range(1, hand.num_links):
    depth[i] = depth[hand.parent[i]] + 1
  links = [np.flatnonzero(depth == d) for d in range(depth.max() + 1)]
  position = np.zeros(hand.num_links, int)
  for level in links:
    position[level] = np.arange(len(level))
  parents = [position[np.asarray(hand.parent)[level]] for level in links[1:]]
  order = np.argsort(np.concatenate(links), kind="stable")
  return links, parents, order


def check_inputs(hand: HandModel, T_world_root, q) -> None:
  """Shape checks always; value checks (NaN) only on concrete arrays, since a traced value is unknown."""
  if jnp.shape(T_world_root) != (4, 4):
    raise TrojaxError(f"T_world_root must have shape (4, 4), got {jnp.shape(T_world_root)}")
  if jnp.shape(q) != (hand.num_joints,):
    raise TrojaxError(f"q must have shape ({hand.num_joints},) for hand {hand.name!r} "
                      f"(joints {list(hand.joint_names)}), got {jnp.shape(q)}")
  for name, x in (("q", q), ("T_world_root", T_world_root)):
    if not isinstance(x, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(x))):
      raise TrojaxError(f"{name} contains NaN or infinite values")


def forward_kinematics(hand: HandModel, T_world_root, q):
  """(4,4), (J,) -> (L,4,4) T_world_link for every link in `hand.link_names`. Single sample."""
  return link_and_joint_frames(hand, T_world_root, q)[0]


# For host-side callers outside any jit (hand loading, link features, closing signs): op by op, a
# new hand's first FK compiles every primitive on its own (1-4 s on two cores); one program per
# hand shape and dtype compiles in ~0.3 s. Inside jitted code call forward_kinematics itself.
jit_forward_kinematics = jax.jit(forward_kinematics)
batch_forward_kinematics = jax.jit(jax.vmap(forward_kinematics, in_axes=(None, 0, 0)))  # (B,4,4), (B,J)


def link_and_joint_frames(hand: HandModel, T_world_root, q):
  """(4,4), (J,) -> (L,4,4) T_world_link and (L,4,4) T_world_joint (the frame each link's joint
  moves about, before its motion; the root's is its own frame). IK's Jacobian needs the second.

  Every link's local transform is computed at once; the chain then takes one batched compose per
  tree level (depth ~6 for a five-finger hand) instead of one per link, which is what a GPU pays
  for in IK's inner loop.
  """
  check_inputs(hand, T_world_root, q)
  q = jnp.asarray(q)
  dtype = jnp.result_type(q.dtype, jnp.asarray(T_world_root).dtype)
  q, T_world_root = q.astype(dtype), jnp.asarray(T_world_root, dtype)
  local = _local_transforms(hand, joint_values(hand, q))
  links, parents, order = _levels(hand)
  T = [T_world_root[None]]
  for level, parent in zip(links[1:], parents):
    T.append(_compose(T[-1][parent], local[level]))
  T_world_link = jnp.concatenate(T)[order]
  T_parent = T_world_link[np.maximum(np.asarray(hand.parent), 0)]
  T_world_joint = _compose(T_parent, jnp.asarray(hand.origin, dtype)).at[0].set(T_world_root)
  return T_world_link, T_world_joint
