"""Stage 1 (supplementary B.1): floating-object grasps from one PPO policy per (hand, object
subset, grasp type).

`floating_grasps` trains trojax's PPO (trojax.data.ppo) on trojax.sim.grasp_env.GraspEnv. A
reward hook inside the jitted iteration adds the diversity bonus (trojax.data.rewards) and saves
every training episode that succeeded into a ring buffer (SAVE_CAPACITY): the wrist pose
relative to the object after lifting (trojax.sim.grasp_env.SAVE_STEP), the joint values then,
the object and the iteration. Saving from the training rollouts, as the supplementary's pipeline
does, costs no second compiled program. The saved grasps are then relaxed for the protocol's
start (trojax.sim.relax, FloatingConfig.relax: fingers opened to at most 3 mm into the object,
the wrist backed off where the palm overlaps it), validated (`holds`: the force protocol in C
MuJoCo, FloatingConfig.validate), and only those that hold are returned.

Object difficulty input (D_obj): for each object, the PPO iteration at which the policy first
reached SUCCESS_HALF = 50% success on it, measured over a window of the last WINDOW iterations'
finished episodes (at least MIN_EPISODES of them, so one lucky episode does not count); None
when it never did within the budget. `steps_to_half` holds these iteration counts and `budget`
the iterations trained (an iteration = one rollout of num_envs x unroll_length env steps and its
update_epochs x num_minibatches gradient steps).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from trojax.data import ppo, rewards
from trojax.errors import TrojaxError

SUCCESS_HALF = 0.5
SAVE_CAPACITY = 8192
WINDOW = 3
MIN_EPISODES = 4


@dataclasses.dataclass(frozen=True)
class FloatingConfig:
  iterations: int = 40
  # unroll_length = the episode length: every iteration is one whole episode per environment.
  ppo: ppo.PPOConfig = ppo.PPOConfig(num_envs=64, unroll_length=18, num_minibatches=4, update_epochs=4,
                                     learning_rate=1e-3, entropy_coef=1e-3, discount=0.97)
  save_capacity: int = SAVE_CAPACITY
  seed: int = 0
  # Keep only the grasps that `holds` (the force protocol and the clutter protocol's object
  # penetration limit): the env's own success rule lets weak grasps through.
  validate: bool = True
  # Processes for that check and the relaxation before it (C MuJoCo, the stage's other cost
  # beside PPO); any count gives the same grasps.
  check_workers: int = 1
  # Relax each saved grasp for the force protocol's start (trojax.sim.relax: fingers opened to at
  # most 3 mm into the object, the wrist backed off any overlap): grasps are saved under load and
  # checked without gravity (3.4x the grasps kept on the tiny preset).
  relax: bool = True


@dataclasses.dataclass(frozen=True)
class FloatingGrasps:
  """Successful floating grasps of one policy: rows (G,), plus per-object learning statistics."""

  hand: str
  grasp_type: str
  object_ids: tuple[str, ...]
  object_index: np.ndarray  # (G,) int, into object_ids
  T_object_root: np.ndarray  # (G,4,4) wrist pose in the object frame
  q: np.ndarray  # (G,J)
  steps_to_half: tuple  # (O,) iteration at which each object first reached 50%, or None
  budget: int  # iterations trained
  success_rate: np.ndarray  # (O,) over the last WINDOW training iterations
  history: list  # PPO metrics per iteration (host)
  saved_by_object: np.ndarray  # (O,) int: episodes saved before validation (the rows kept are fewer)
  # (O,2) int: saved episodes validation rejected, [moved more than 2 cm under the force protocol,
  # held but penetrating the object more than 5 mm]; zeros when not validated.
  rejected_by_object: np.ndarray


def _steps_to_half(history: list, num_objects: int) -> list:
  succ = np.stack([np.asarray(h["terminal_sum/success_by_object"], np.float64) for h in history])
  eps = np.stack([np.asarray(h["terminal_sum/episodes_by_object"], np.float64) for h in history])
  out = [None] * num_objects
  for i in range(len(history)):
    lo = max(0, i - WINDOW + 1)
    s, e = succ[lo:i + 1].sum(0), eps[lo:i + 1].sum(0)
    for o in range(num_objects):
      if out[o] is None and e[o] >= MIN_EPISODES and s[o] / e[o] >= SUCCESS_HALF:
        out[o] = i + 1
  return out


def _ring_init(J: int, capacity: int):
  return {"T_object_root": jnp.zeros((capacity, 4, 4), jnp.float32), "q": jnp.zeros((capacity, J), jnp.float32),
          "object": jnp.zeros(capacity, jnp.int32), "iteration": jnp.zeros(capacity, jnp.int32),
          "filled": jnp.zeros(capacity, bool), "cursor": jnp.zeros((), jnp.int32)}


def _hook(reward_cfg):
  """Diversity bonus + saving successful episode ends; state = (bank, ring, iteration)."""
  diversity = rewards.diversity_hook(reward_cfg)

  def hook(state, tr):
    bank, ring, it = state
    bank, extra = diversity(bank, tr)
    ends = ((tr.done > 0.5) & (tr.metrics["success"] > 0.5)).reshape(-1)
    flat = lambda x: x.reshape((-1,) + x.shape[2:])
    rows = {"T_object_root": flat(tr.info["T_object_root"]), "q": flat(tr.info["q_grasp"]),
            "object": flat(tr.info["object"]), "iteration": jnp.full(ends.shape, it, jnp.int32)}
    return (bank, rewards.ring_add(ring, rows, ends), it + 1), extra

  return hook


def floating_grasps(hand, object_ids, grasp_type: str, cfg: FloatingConfig = FloatingConfig(), *,
                    env_config=None, progress: bool = True, on_lowered=None) -> FloatingGrasps:
  """Train the policy for (hand, object subset, grasp type) and collect its successful grasps.
  on_lowered: ppo.train's, called once PPO's iteration is traced, before XLA compiles it."""
  from trojax.sim.check import float32
  from trojax.sim.grasp_env import EnvConfig, GraspEnv

  if cfg.iterations < 1:
    raise TrojaxError(f"FloatingConfig: iterations must be >= 1, got {cfg.iterations}")
  # The env's approach poses depend on env_config.seed only, so both grasp types of a subset
  # share them (and their host-side table); cfg.seed drives PPO.
  env_cfg = dataclasses.replace(env_config or EnvConfig(), grasp_type=grasp_type)
  env = GraspEnv(hand, tuple(object_ids), env_cfg)
  if progress and env.aim_prior is not None:
    aims, prior = env.aim_prior
    print(f"approach aim: {np.linalg.norm(env.aim) * 100:.1f} cm from the palm centre; closing prior "
          "there and at the other candidates: " + ", ".join(
              f"{np.linalg.norm(a) * 100:.1f} cm {p:.0%}" for a, p in zip(aims, prior)))
  if cfg.ppo.unroll_length % env.episode_length:
    raise TrojaxError(f"FloatingConfig.ppo.unroll_length={cfg.ppo.unroll_length}: must be a multiple of "
                      f"the episode length {env.episode_length} (whole episodes per iteration)")
  k_train = jax.random.split(jax.random.PRNGKey(cfg.seed))[0]
  with float32():
    hook0 = (rewards.bank_init(env._feature_size), _ring_init(hand.num_joints, cfg.save_capacity),
             jnp.zeros((), jnp.int32))
    state, history = ppo.train(env, cfg.ppo, iterations=cfg.iterations, key=k_train,
                               reward_hook=_hook(env_cfg.rewards), hook_init=hook0, progress=progress,
                               on_lowered=on_lowered)
    ring = jax.device_get(state.hook[1])
  filled = np.asarray(ring["filled"])
  O = env.num_objects
  obj = np.asarray(ring["object"])[filled].astype(np.int64)
  T = _orthonormalise(np.asarray(ring["T_object_root"])[filled])
  q = np.clip(np.asarray(ring["q"], np.float64)[filled], hand.lower, hand.upper)
  saved = np.bincount(obj, minlength=O)
  rejected = np.zeros((O, 2), np.int64)
  if cfg.relax and len(q):
    T, q = _relaxed(hand, object_ids, obj, T, q, progress=progress, workers=cfg.check_workers)
  if cfg.validate and len(q):
    held, moved, deep = _verdicts(hand, object_ids, obj, T, q, progress=progress, workers=cfg.check_workers)
    keep = held & ~deep
    rejected = np.stack([np.bincount(obj[~held], minlength=O), np.bincount(obj[held & deep], minlength=O)], 1)
    if progress:  # why the env's successes fail: the lead for stage 1's yield
      n_moved, n_deep = rejected.sum(0)
      print(f"validation: kept {keep.sum()} of {len(q)} saved; moved > 2 cm {n_moved} (median "
            f"{np.median(moved[~held]) * 100 if n_moved else 0:.1f} cm), held but > 5 mm into the object {n_deep}")
    obj, T, q = obj[keep], T[keep], q[keep]
  last = history[-min(WINDOW, len(history)):]
  succ = sum(np.asarray(h["terminal_sum/success_by_object"]) for h in last)
  eps = sum(np.asarray(h["terminal_sum/episodes_by_object"]) for h in last)
  rate = np.asarray(succ, np.float64) / np.maximum(np.asarray(eps, np.float64), 1)
  return FloatingGrasps(hand.name, grasp_type, tuple(object_ids), obj, T, q,
                        tuple(_steps_to_half(history, O)), len(history), rate, history, saved, rejected)


def _relaxed(hand, object_ids, object_index, T_object_root, q, *, progress: bool, workers: int) -> tuple:
  """(T_object_root, q) relaxed for the force protocol's start, object by object (trojax.sim.relax),
  over the check's processes (on Allegro and Shadow it costs about a quarter of the check)."""
  from trojax.sim.relax import MAX_DEPTH, relax_scenes

  rows, jobs = _jobs(object_ids, object_index, T_object_root, q)
  T, q, shift = T_object_root.copy(), q.copy(), np.zeros(len(q))
  opened = np.zeros(len(q), bool)
  for r, (T_r, q_r, shift_r) in zip(rows, relax_scenes(hand, jobs, workers=workers, progress=progress)):
    opened[r] = np.any(q_r != q[r], axis=-1)
    T[r], q[r], shift[r] = T_r, q_r, shift_r
  if progress:
    moved = shift > 0
    median = np.median(shift[moved]) * 1000 if moved.any() else 0.0
    print(f"relax: opened {opened.sum()} of {len(q)} saved grasps' fingers to at most "
          f"{MAX_DEPTH * 1000:.0f} mm into the object; backed {moved.sum()} wrists off it "
          f"(median {median:.1f} mm)")
  return T, q


def _jobs(object_ids, object_index, T_object_root, q) -> tuple[list, list]:
  """Grasps grouped by object -> (row indices per object present, [(Scene.single(object), T, q)])."""
  from trojax.data.objects import scene_object
  from trojax.scene.scene import Scene

  rows = [(oid, np.flatnonzero(object_index == o)) for o, oid in enumerate(object_ids)]
  rows = [(oid, r) for oid, r in rows if r.size]
  return [r for _, r in rows], [(Scene.single(scene_object(oid)), T_object_root[r], q[r]) for oid, r in rows]


def holds(hand, object_ids, object_index, T_object_root, q, *, progress: bool = False,
          workers: int = 1) -> np.ndarray:
  """(G,) bool: the grasp passes the force protocol with its object alone (C MuJoCo, which needs no
  compile: tens of milliseconds a grasp) and penetrates it by at most the clutter protocol's
  limit, so that a grasp kept can pass both checks trojax judges grasps by. workers: processes
  for the check, one pool over every object (the verdicts are the same with any count).

  On the tiny preset's objects (procedural:1, 12 PPO iterations) about one saved episode in seven
  passes as saved, and 110 of 237 once relaxed (trojax.sim.relax, 2026-12-16): the env counts a
  success when the object stays within MAX_SLIP over a short lift under its weight, and the
  protocols reopen the fingers 25% and reclose them onto a free object without gravity.
  """
  held, _, deep = _verdicts(hand, object_ids, object_index, T_object_root, q, progress=progress, workers=workers)
  return held & ~deep


def _verdicts(hand, object_ids, object_index, T_object_root, q, *, progress: bool, workers: int):
  """-> (held (G,) bool: the force protocol's success, displacement (G,) m, deep (G,) bool: object
  penetration over the clutter protocol's limit), each grasp with its object alone."""
  from trojax.sim.check import MAX_PEN_OBJECT, reference_check_scenes

  held, moved, deep = np.zeros(len(q), bool), np.zeros(len(q)), np.zeros(len(q), bool)
  rows, jobs = _jobs(object_ids, object_index, T_object_root, q)
  reps = reference_check_scenes(hand, jobs, protocol="force", progress=progress, workers=workers)
  for r, rep in zip(rows, reps):
    held[r], moved[r], deep[r] = rep.success, rep.displacement, rep.penetration_object > MAX_PEN_OBJECT
  return held, moved, deep


def _orthonormalise(T: np.ndarray) -> np.ndarray:
  """float32 simulation poses -> float64 rigid transforms (rotation re-projected onto SO(3))."""
  T = np.array(T, np.float64)
  if len(T):
    u, _, vt = np.linalg.svd(T[:, :3, :3])
    T[:, :3, :3] = u @ vt
    T[:, 3] = [0, 0, 0, 1]
  return T
