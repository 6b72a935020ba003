"""Relax a grasp saved under load into one the force protocol starts cleanly from.

Stage 1 saves PPO's grasps lifted and settled against the object's weight: the fingers squeeze
toward their closing limits and sink into the soft contacts (median 5.6 mm at the grasp on the
tiny preset), and the palm sits about 1 mm into the object. The force protocol turns gravity off
and starts with the fingers opened 25%: the palm's overlap is then the only contact left, and it
pushes the free object away before the fingers close on it. On the tiny preset's raw stage-1
episodes (procedural:1, 2026-12-16), 152 of 237 started with the palm in contact, 162 of the 194
that failed had no contact left after closing, and the relaxation below raised the grasps kept
(held, at most 5 mm into the object) from 32 to 110.

`relax_scenes`, per grasp, on C MuJoCo collision only (no stepping: 7-48 ms a grasp on 2 cores
against 91-203 ms for the force check, experiments/bench_relax.py), over the check's worker pool:
1. Open: q moved the smallest of OPENINGS (fractions of the way toward the opening limits, as
   the protocol's start moves it) at which no finger is more than MAX_DEPTH into the object.
2. Back off: at that q's protocol start, the wrist moved along the deepest hand-object contact's
   normal by its depth plus MARGIN, repeated until nothing overlaps (at most ITERATIONS times).
   With protocol="clutter" (the held-out evaluation's check) the scene's environment counts
   too: the overlaps of the hand and the arm proxy with the table, walls and obstacles, at the
   protocol start and at the grasp itself (where that check measures them, failing at 2 mm),
   are backed off the same way. Opening (1) stays the object's: wider fingers do not lift a palm
   off a table, they only loosen the grasp.
A grasp that already starts clean is returned unchanged. Link values come from
trojax.hand.model.joint_values, as in the check's own C MuJoCo run.
"""

from __future__ import annotations

import copy
import dataclasses

import jax
import mujoco
import numpy as np

from trojax.hand.model import joint_values
from trojax.sim import check
from trojax.sim.build import SimOptions, build_sim
from trojax.sim.closing import opened, protocol_targets

# Up to 30%: at 15% 68 of the 74 Schunk SVH grasps that held were still 5-12 mm into the object
# (kept 6 of 114); at 30% every one that held was kept, 57 of 114 (68 with 5995197's mimic
# damping; 2026-12-17). Smaller first, so a grasp that fits at 15% is relaxed as before.
OPENINGS = (0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.15, 0.2, 0.25, 0.3)
MAX_DEPTH = 0.003  # m: under the clutter protocol's 5 mm, with room for the reclosing squeeze
MARGIN = 5e-4  # m past the deepest overlap (backing off alone held 135 of 237 on the tiny preset; 1 mm: 126)
ITERATIONS = 4


def relax_scenes(hand, jobs, *, protocol: str = "force", signs=None, options: SimOptions | None = None,
                 description=None, workers: int = 1,
                 progress: bool = False) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
  """jobs [(scene, T_world_root (G,4,4), q (G,J))] -> per job (T_world_root (G,4,4), q (G,J),
  shift (G,) m: how far each wrist moved). protocol: the check the grasps go to next; "force"
  counts the scene's object alone (its scene), "clutter" the environment as well.
  workers: processes, as the check's (the same results with any count)."""
  from tqdm import tqdm

  check._check_workers(workers)
  h, prepared = check._hand(hand), []
  for scene, T_world_root, q in jobs:
    _, T, qs, sg = check._inputs(h, scene, T_world_root, q, protocol, signs)
    sim = build_sim(h, check._description(h, description), scene, protocol, options or SimOptions())
    cand = opened(h, qs[:, None], sg, np.asarray(OPENINGS)[:, None])  # (G,K,J): every opening
    prepared.append((sim, T, cand, np.stack([cand, protocol_targets(h, cand, sg)[0]])))
  if not prepared:
    return []
  # Link values of every job at once: one vmapped call, not one per job (each its own trace).
  values = _values(h, np.concatenate([v.reshape(-1, v.shape[-1]) for *_, v in prepared]))
  batches, lo = [], 0
  for sim, T, _, both in prepared:
    n = both[..., 0].size
    grasp, start = values[lo:lo + n].reshape(both.shape[:-1] + values.shape[-1:])
    lo += n
    host = dataclasses.replace(sim, hand=None, scene=None)  # picklable, no jax
    hand_g, obj_g, arm_g, env_g = (set(map(int, g)) for g in
                                   (sim.hand_geoms, sim.object_geoms, sim.arm_geoms, sim.env_geoms))
    geoms = hand_g, obj_g, hand_g | arm_g, env_g  # what meets the object, what meets the environment
    batches.append((host, geoms, T, grasp, start))
  bar = tqdm(total=sum(len(b[2]) for b in batches), desc="relax (C MuJoCo)", disable=not progress)
  picks_per_job = check.per_grasp_rows(_relax, batches, workers, bar)
  bar.close()
  out = []
  for (_, T, cand, _), picks in zip(prepared, picks_per_job):
    k = np.array([p[0] for p in picks], np.int64)
    moved = np.array([p[1] for p in picks]).reshape(-1, 3)
    T = T.copy()
    T[:, :3, 3] += moved
    out.append((T, cand[np.arange(len(T)), k], np.linalg.norm(moved, axis=-1)))
  return out


def _values(hand, q) -> np.ndarray:
  """(N,J) -> (N,L) link joint values."""
  return np.asarray(jax.vmap(lambda v: joint_values(hand, v))(q))


def _relax(sim, geoms, T, values, starts) -> tuple[int, np.ndarray]:
  """One grasp, its links at every opening's grasp (K,L) and protocol start (K,L) -> (the opening
  picked: the least that leaves every finger at most MAX_DEPTH into the object, else the widest;
  (3,) world translation that takes the hand at that start off the object, and, where the sim
  has one, off the environment at that start and at the grasp)."""
  m = copy.copy(sim.model)
  m.body_quat[sim.root_body] = check._mat_to_quat(T[None, :3, :3])[0]
  d = mujoco.MjData(m)
  k = next((k for k, v in enumerate(values) if _fits(_overlap(sim, m, d, geoms, v, T[:3, 3], env=False))),
           len(values) - 1)
  shift = np.zeros(3)
  for _ in range(ITERATIONS):
    deepest = _overlap(sim, m, d, geoms, starts[k], T[:3, 3] + shift)
    if len(geoms[3]):  # the grasp's own q, where the clutter check measures the environment
      deepest = _deeper(deepest, _overlap(sim, m, d, geoms, values[k], T[:3, 3] + shift, obj=False))
    if deepest is None:
      break
    depth, normal = deepest
    shift += normal * (depth + MARGIN)
  return k, shift


def _fits(deepest) -> bool:
  return deepest is None or deepest[0] <= MAX_DEPTH


def _deeper(a, b):
  return a if b is None or (a is not None and a[0] >= b[0]) else b


def _overlap(sim, m, d, geoms, values, wrist, *, obj: bool = True, env: bool = True):
  """The deepest overlap of the hand with the object (obj) and of the hand or arm proxy with the
  environment (env), with the hand's links at `values` (L,) and the wrist at `wrist` (3,) ->
  (depth m, unit normal from the object or environment toward the hand), or None."""
  hand_g, obj_g, hand_arm_g, env_g = geoms
  m.body_pos[sim.root_body] = wrist
  d.qpos[sim.hand_qpos] = values[sim.hand_links]
  mujoco.mj_forward(m, d)
  best = None
  for c in d.contact[:d.ncon]:
    if c.dist >= 0:
      continue
    g1, g2 = int(c.geom1), int(c.geom2)
    for other, mine, on in ((obj_g, hand_g, obj), (env_g, hand_arm_g, env)):
      if on and ((g1 in other and g2 in mine) or (g2 in other and g1 in mine)):
        # MuJoCo's contact normal points from geom1 to geom2.
        best = _deeper(best, (-float(c.dist), np.array(c.frame[:3]) * (1.0 if g1 in other else -1.0)))
  return best
