"""Relax a grasp saved under load into one the force protocol starts cleanly from.

Stage 1 saves PPO's grasps lifted and settled against the object's weight: the fingers squeeze
toward their closing limits and sink into the soft contacts (median 5.6 mm at the grasp on the
tiny preset), and the palm sits about 1 mm into the object. The force protocol turns gravity off
and starts with the fingers opened 25%: the palm's overlap is then the only contact left, and it
pushes the free object away before the fingers close on it. On the tiny preset's raw stage-1
episodes (procedural:1, 2026-12-16), 152 of 237 started with the palm in contact, 162 of the 194
that failed had no contact left after closing, and the relaxation below raised the grasps kept
(held, at most 5 mm into the object) from 32 to 110.

`relax_scenes`, per grasp, on C MuJoCo collision only (no stepping: well under a millisecond):
1. Open: q moved the smallest of OPENINGS (fractions of the way toward the opening limits, as
   the protocol's start moves it) at which no finger is more than MAX_DEPTH into the object.
2. Back off: at that q's protocol start, the wrist moved along the deepest hand-object contact's
   normal by its depth plus MARGIN, repeated until nothing overlaps (at most ITERATIONS times).
A grasp that already starts clean is returned unchanged.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from trojax.sim import check
from trojax.sim.build import SimOptions, build_sim
from trojax.sim.closing import protocol_targets

OPENINGS = (0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.15)
MAX_DEPTH = 0.003  # m: under the clutter protocol's 5 mm, with room for the reclosing squeeze
MARGIN = 5e-4  # m past the deepest overlap (backing off alone held 135 of 237 on the tiny preset; 1 mm: 126)
ITERATIONS = 4


def relax_scenes(hand, jobs, *, signs=None, options: SimOptions | None = None,
                 description=None) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
  """jobs [(scene, T_world_root (G,4,4), q (G,J))] -> per job (T_world_root (G,4,4), q (G,J),
  shift (G,) m: how far each wrist moved). The scene's object alone counts (the force
  protocol's scene)."""
  out = []
  for scene, T_world_root, q in jobs:
    h, T, qs, sg = check._inputs(hand, scene, T_world_root, q, "force", signs)
    sim = build_sim(h, check._description(h, description), scene, "force", options or SimOptions())
    qs = np.array([_open(sim, h, sg, T[g], qs[g]) for g in range(len(T))]).reshape(qs.shape)
    v_start = _link_values(h, protocol_targets(h, qs, sg)[0])
    moved = np.array([_back_off(sim, T[g], v_start[g]) for g in range(len(T))]).reshape(-1, 3)
    T = T.copy()
    T[:, :3, 3] += moved
    out.append((T, qs, np.linalg.norm(moved, axis=-1)))
  return out


def _open(sim, hand, signs, T, q) -> np.ndarray:
  """(J,) q opened the least of OPENINGS that leaves every overlap at most MAX_DEPTH (the widest
  when none does)."""
  d, m = _data(sim, T)
  open_limit = np.where(signs > 0, hand.lower, hand.upper)
  for f in OPENINGS:
    q_f = q + f * (open_limit - q) * (signs != 0)
    deepest = _overlap(sim, m, d, _link_values(hand, q_f), T[:3, 3])
    if deepest is None or deepest[0] <= MAX_DEPTH:
      return q_f
  return q_f


def _back_off(sim, T, v_start) -> np.ndarray:
  """(3,) world translation that takes the hand at its start configuration off the object."""
  d, m = _data(sim, T)
  shift = np.zeros(3)
  for _ in range(ITERATIONS):
    deepest = _overlap(sim, m, d, v_start, T[:3, 3] + shift)
    if deepest is None:
      break
    depth, normal = deepest
    shift += normal * (depth + MARGIN)
  return shift


def _data(sim, T):
  m = copy.copy(sim.model)
  m.body_quat[sim.root_body] = check._mat_to_quat(T[None, :3, :3])[0]
  return mujoco.MjData(m), m


def _overlap(sim, m, d, values, wrist):
  """The deepest hand-object overlap with the hand's links at `values` (L,) and the wrist at
  `wrist` (3,) -> (depth m, unit normal from the object toward the hand), or None."""
  m.body_pos[sim.root_body] = wrist
  d.qpos[sim.hand_qpos] = values[sim.hand_links]
  mujoco.mj_forward(m, d)
  hand_g, obj_g = set(map(int, sim.hand_geoms)), set(map(int, sim.object_geoms))
  best = None
  for c in d.contact[:d.ncon]:
    g1, g2 = int(c.geom1), int(c.geom2)
    if c.dist < 0 and ((g1 in obj_g and g2 in hand_g) or (g2 in obj_g and g1 in hand_g)):
      if best is None or -c.dist > best[0]:
        # MuJoCo's contact normal points from geom1 to geom2.
        best = (-float(c.dist), np.array(c.frame[:3]) * (1.0 if g1 in obj_g else -1.0))
  return best


def _link_values(hand, q) -> np.ndarray:
  """trojax.hand.model.joint_values in numpy over leading axes: (..., J) -> (..., L)."""
  q = np.asarray(q, np.float64)
  q_ext = np.concatenate([q, np.zeros(q.shape[:-1] + (1,))], -1)
  src = np.asarray(hand.source)
  return np.asarray(hand.multiplier) * q_ext[..., src] + np.asarray(hand.offset) * (src >= 0)
