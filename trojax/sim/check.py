"""The simulated grasp check: `check_grasps(hand, scene, T_world_root, q, protocol=...)`.

One MJX model per (hand, scene, protocol) (trojax.sim.build); the wrist pose of each grasp enters
as the root body's pose, one grasp is a `lax.scan` over `mjx.step`, and `jax.vmap` runs a batch.
Runs in float32: x64 is switched off inside the check (MJX on GPUs and its warp backend are
float32, and mixing precisions breaks the scan carry), and implicit rank promotion allowed (MJX's
own code relies on it). `reference_check` runs the same protocol in C MuJoCo, float64.
`SimOptions(impl="warp")` runs the force protocol's steps on MJX's warp implementation (MuJoCo
Warp) instead, each grasp moving the object rather than the hand (trojax.sim.check_warp).
`devices=N` (or a sequence of jax devices) splits each compiled call's batch evenly over several
devices of one host, which run at once: `jax.shard_map` over a 1-D mesh around the vmapped
single-grasp function, model and data replicated, grasps and report split (trojax.sim.devices);
each device set compiles its own programs. A report of one call (G a multiple of the device
count, one chunk) is returned as the devices left it, split over them.

Protocols (REFERENCE.md §5, issue 4):
* "force" (D(R,O)/T(R,O)'s Isaac check): gravity off, hand base fixed, the object alone (the
  scene's environment is left out). Joints start 25% of the way from q toward their opening
  limit and are driven toward targets 15% of the way toward their closing limit (closing
  direction per joint: trojax.sim.closing), 1 s; then a force of 0.5 x object mass (N) along
  +x, +y, +z, -x, -y, -z (world axes), 1 s each, applied at the object's centre of mass.
  Success: the object's centre of mass never moves more than 2 cm from where it was after
  closing, over all six force phases ("moved at most 2 cm"; the largest distance is reported).
  Penetration is reported but, as in the original, not a failure reason.
* "clutter": gravity on, the whole scene present. The grasp fails at once (reason
  penetration_env / penetration_object, the environment checked first) if, at the grasp as
  given, the hand or the arm proxy penetrates the environment by more than 2 mm or the hand
  penetrates the object by more than 5 mm; otherwise close as above (1 s), then lift the wrist
  10 cm straight up in 1 s (linear ramp of the slide target). Success: the object rose at least
  8 cm and its centre of mass, in the root frame, is within 2 cm of where it was after closing
  (reported as the displacement).

Penetration is the largest contact depth MJX's collision reports at the grasp (q and wrist as
given, before the hand is opened), over hand-object pairs (penetration_object) and hand/arm-
environment pairs (penetration_env): the depth of overlap of the collision shapes (convex hulls
for meshes), 0 when they do not touch. `contacts` is the number of hand collision geoms within
0.5 mm of the object at the end of closing. Steps: 1400 for "force", 400 for "clutter", at 5 ms.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np

from trojax.errors import TrojaxError
from trojax.hand.model import HandModel, joint_values
from trojax.scene.scene import Scene
from trojax.sim.build import PROTOCOLS, Sim, SimOptions, build_sim
from trojax.sim.closing import closing_signs, protocol_targets
from trojax.sim.devices import check_devices, device_key, padded, put_split, replicate, sharding, split

REASONS = ("success", "penetration_env", "penetration_object", "displaced", "not_lifted",
           "moved_in_hand", "unstable")
SUCCESS, PENETRATION_ENV, PENETRATION_OBJECT, DISPLACED, NOT_LIFTED, MOVED_IN_HAND, UNSTABLE = range(7)

CLOSE_S, FORCE_S, LIFT_S = 1.0, 1.0, 1.0  # phase durations
FORCE_PER_KG = 0.5  # N per kg of object mass
MAX_DISPLACEMENT = 0.02  # m
LIFT, MIN_RISE = 0.10, 0.08  # m
MAX_PEN_OBJECT, MAX_PEN_ENV = 0.005, 0.002  # m
TOUCH = 5e-4  # m, contact distance counted as touching
_LIMIT_TOL = 1e-4  # q may exceed a limit by this much (rounding) before it is an error
_DIRECTIONS = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1]], np.float64)


@dataclasses.dataclass(frozen=True)
class GraspReport:
  """Per grasp (G,): `reason` indexes REASONS (`GraspReport.names`)."""

  success: jax.Array  # bool
  displacement: jax.Array  # m: force, largest object travel; clutter, in-hand travel
  penetration_object: jax.Array  # m
  penetration_env: jax.Array  # m (0 for the force protocol, which has no environment)
  contacts: jax.Array  # int
  reason: jax.Array  # int
  names = REASONS

  def summary(self) -> dict[str, int]:
    """How many grasps ended for each reason."""
    r = np.asarray(self.reason)
    return {n: int((r == k).sum()) for k, n in enumerate(REASONS) if (r == k).any()}


jax.tree_util.register_dataclass(
    GraspReport, data_fields=["success", "displacement", "penetration_object", "penetration_env",
                              "contacts", "reason"], meta_fields=[])


@contextlib.contextmanager
def float32():
  """jax in 32-bit types (x64 off) with implicit rank promotion allowed (MJX's own code relies
  on it, and callers, like trojax's tests, may run with it raising); old and new jax alike."""
  with contextlib.ExitStack() as stack:
    for name, value in (("jax_enable_x64", False), ("jax_numpy_rank_promotion", "allow")):
      state = getattr(jax, name[len("jax_"):], None)  # jax >= 0.8: config states are contexts
      if state is not None and callable(state):
        stack.enter_context(state(value))
      else:
        prev = getattr(jax.config, name)
        jax.config.update(name, value)
        stack.callback(jax.config.update, name, prev)
    yield


# --------------------------------------------------------------------------- the public check


def check_grasps(hand, scene: Scene, T_world_root, q, *, protocol: str = "force",
                 batch_size: int | None = None, signs=None, options: SimOptions | None = None,
                 description=None, devices=None) -> GraspReport:
  """Simulate G grasps: T_world_root (G,4,4) wrist poses, q (G,J) joints -> GraspReport (G,).

  hand: a HandModel (library, procedural or with `description`) or a name for trojax.load_hand.
  batch_size: grasps per compiled call (the last chunk is padded); one compile per size.
  signs: (J,) closing directions overriding trojax.sim.closing.closing_signs(hand).
  devices: None (the default device), n (the first n of jax.devices()) or a sequence of jax
    devices: each call's batch split evenly over them (trojax.sim.devices), batch_size rounded
    up to a multiple of their number.
  """
  devs = check_devices(devices)
  hand, T, qs, signs = _inputs(hand, scene, T_world_root, q, protocol, signs)
  runner = _runner(hand, description, scene, protocol, options or SimOptions(), signs, devs)
  G = T.shape[0]
  chunk = padded(_batch(batch_size, G), devs)
  pos, quat = T[:, :3, 3], _mat_to_quat(T[:, :3, :3])
  outs = []
  for s in range(0, G, chunk):
    idx = np.minimum(np.arange(s, s + chunk), G - 1)  # pad with the last grasp
    outs.append(runner(pos[idx], quat[idx], qs[idx]))
  if len(outs) == 1 and chunk == G:
    return outs[0]  # as the devices left it (split over them, with several)
  return jax.tree_util.tree_map(lambda *x: jnp.concatenate(x)[:G], *outs)


def compile_check(hand, scene: Scene, batch_size: int, *, protocol: str = "force", signs=None,
                  options: SimOptions | None = None, description=None, devices=None) -> None:
  """Compile, without running, the program `check_grasps` would run for these arguments and
  `batch_size` grasps per call, so that a later call starts at once: MJX's compile takes
  minutes on a CPU, and the training loop's evaluator does it here in a thread while it trains."""
  devs = check_devices(devices)
  hand, signs = _setup(hand, scene, protocol, signs)
  runner = _runner(hand, description, scene, protocol, options or SimOptions(), signs, devs)
  runner.compile(padded(_batch(batch_size, 1), devs))


def _batch(batch_size, G: int) -> int:
  chunk = int(batch_size) if batch_size else min(4096, 1 << (G - 1).bit_length())
  if chunk < 1:
    raise TrojaxError(f"batch_size: must be positive, got {batch_size}")
  return chunk


def reference_check_grasps(hand, scene: Scene, T_world_root, q, *, protocol: str = "force",
                           signs=None, options: SimOptions | None = None, description=None,
                           progress: bool = False, workers: int = 1) -> GraspReport:
  """check_grasps in C MuJoCo (float64), one grasp after another on the host (reference_check).

  Nothing to compile, so on a CPU this is the fast way to check a few hundred grasps (a force
  check of procedural:1 on a primitive takes tens of milliseconds, where the MJX program takes
  minutes to compile and run), and the independent reference the MJX path is held to.
  workers > 1 splits the grasps over that many processes (spawned: each imports trojax, ~2 s,
  so it pays from a few hundred grasps on); the results are the same as with one.
  """
  return reference_check_scenes(hand, [(scene, T_world_root, q)], protocol=protocol, signs=signs,
                                options=options, description=description, progress=progress,
                                workers=workers)[0]


def reference_check_scenes(hand, jobs, *, protocol: str = "force", signs=None,
                           options: SimOptions | None = None, description=None,
                           progress: bool = False, workers: int = 1) -> list[GraspReport]:
  """reference_check_grasps for one hand in several scenes: jobs [(scene, T_world_root (G,4,4),
  q (G,J))] -> one GraspReport per job. One progress bar, and with workers > 1 one pool of
  processes for every job, so that checking many small batches (stage 1's grasps, object by
  object) pays the processes' start once; the results are the same as with one."""
  return [_report(r) for r in _reference_rows(hand, jobs, protocol, signs, options, description,
                                              progress, workers)]


def reference_travel_by_pull(hand, scene: Scene, T_world_root, q, *, signs=None,
                             options: SimOptions | None = None, description=None,
                             progress: bool = False, workers: int = 1) -> np.ndarray:
  """(G,6) m: the force check's largest object travel so far after each of its six pulls, in C
  MuJoCo (the last column is GraspReport.displacement). A grasp has failed for good once a value
  passes MAX_DISPLACEMENT, which SimOptions.early_exit relies on (experiments/early_exit.py counts
  how soon grasps fail)."""
  rows, = _reference_rows(hand, [(scene, T_world_root, q)], "force", signs, options, description,
                          progress, workers)
  return np.array([r["travel_by_pull"] for r in rows], np.float64)


def reference_step_timers(hand, scene: Scene, T_world_root, q, *, protocol: str = "force", signs=None,
                          options: SimOptions | None = None, description=None,
                          progress: bool = False) -> tuple[GraspReport, dict]:
  """The C MuJoCo check with MuJoCo's stage timers on: (GraspReport, {stage: (seconds, calls)}
  summed over the grasps' protocol steps), stages as mjtTimer names less "mjTIMER_" ("STEP",
  "POS_COLLISION", "CONSTRAINT", ...). Says where a step's time goes (experiments/step_cost.py).
  One process: the timer callback is this process's, set for the call and restored after."""
  import mujoco

  previous = mujoco.get_mjcb_time()
  mujoco.set_mjcb_time(_wall_clock())
  try:
    rows, = _reference_rows(hand, [(scene, T_world_root, q)], protocol, signs, options, description,
                            progress, 1)
  finally:
    mujoco.set_mjcb_time(previous)
  total = {k: (sum(r["timers"][k][0] for r in rows), sum(r["timers"][k][1] for r in rows))
           for k in rows[0]["timers"]}
  return _report(rows), total


def _wall_clock():
  """A seconds clock for mjcb_time: libgomp's omp_get_wtime, a C function (a Python callable costs
  about a microsecond each of MuJoCo's ~20 timer calls a step), else time.perf_counter."""
  import ctypes
  import ctypes.util
  import time

  lib = ctypes.util.find_library("gomp")
  if lib is None:
    return time.perf_counter
  clock = ctypes.CDLL(lib).omp_get_wtime
  clock.restype, clock.argtypes = ctypes.c_double, []
  return clock


def _reference_rows(hand, jobs, protocol, signs, options, description, progress, workers) -> list[list[dict]]:
  from tqdm import tqdm

  _check_workers(workers)
  batches = []
  for scene, T_world_root, q in jobs:
    h, T, qs, sg = _inputs(hand, scene, T_world_root, q, protocol, signs)
    sim = build_sim(h, _description(h, description), scene, protocol, options or SimOptions())
    batches.append(_reference_inputs(sim, sg, T, qs))
  bar = tqdm(total=sum(len(b[2]) for b in batches), desc=f"{protocol} check (C MuJoCo)",
             disable=not progress)
  rows = per_grasp_rows(_reference_run, batches, workers, bar)
  bar.close()
  return rows


def _report(rows: list[dict]) -> GraspReport:
  col = lambda k, dt: np.array([r[k] for r in rows], dt)
  return GraspReport(col("success", bool), col("displacement", np.float64), col("penetration_object", np.float64),
                     col("penetration_env", np.float64), col("contacts", np.int64), col("reason", np.int64))


def _check_workers(workers) -> None:
  if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
    raise TrojaxError(f"workers: expected a positive int, got {workers!r}")


def per_grasp_rows(run, batches: list, workers: int, bar) -> list[list]:
  """run(shared0, shared1, *grasp g's slices) for every grasp g of every batch (shared0, shared1,
  *per-grasp arrays) -> results per batch, in grasp order; with workers > 1 in contiguous chunks
  over that many spawned processes (`run` a module-level function, so that it pickles by name).
  The C MuJoCo check and trojax.sim.relax both run through it."""
  if workers == 1:
    out = []
    for args in batches:
      out.append([])
      for g in range(len(args[2])):
        out[-1].append(run(*_grasp(args, g)))
        bar.update(1)
    return out
  import concurrent.futures
  import multiprocessing

  # About four chunks per process over all batches balance the load; a chunk never spans two
  # batches (each carries its own model). Spawn, not fork: the parent has jax's threads running.
  size = max(1, -(-sum(len(b[2]) for b in batches) // (4 * workers)))
  ctx = multiprocessing.get_context("spawn")
  out = [[] for _ in batches]
  with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
    futures = [(i, pool.submit(_chunk, run, _slice(args, lo, lo + size)))
               for i, args in enumerate(batches) for lo in range(0, len(args[2]), size)]
    for i, f in futures:  # in submission order, so rows stay in grasp order
      rows = f.result()
      out[i].extend(rows)
      bar.update(len(rows))
  return out


def _slice(args, lo: int, hi: int) -> tuple:
  host, shared, *per_grasp = args
  return (host, shared, *(a[lo:hi] for a in per_grasp))


def _chunk(run, args) -> list:
  """run for every grasp of a batch (a worker's share)."""
  return [run(*_grasp(args, g)) for g in range(len(args[2]))]


def _inputs(hand, scene, T_world_root, q, protocol, signs):
  """The argument checks both entry points share -> (HandModel, T (G,4,4), q (G,J), signs (J,))."""
  hand, signs = _setup(hand, scene, protocol, signs)
  T, qs = _check_grasps_input(hand, T_world_root, q)
  return hand, T, qs, signs


def _setup(hand, scene, protocol, signs):
  """The checks of everything but the grasps -> (HandModel, signs (J,))."""
  hand = _hand(hand)
  if protocol not in PROTOCOLS:
    raise TrojaxError(f"protocol: expected one of {PROTOCOLS}, got {protocol!r}")
  if not isinstance(scene, Scene):
    raise TrojaxError(f"scene: expected a trojax.Scene, got {type(scene).__name__}")
  scene.require_geometry("the simulated grasp check")
  if protocol == "clutter" and scene.env.kind == "none" and not scene.obstacles:
    raise TrojaxError("scene: protocol='clutter' needs an environment (Scene.tabletop or "
                      "Scene.make(env=...)); use protocol='force' for a lone object")
  return hand, (_default_signs(hand) if signs is None else _check_signs(hand, signs))


def _hand(hand) -> HandModel:
  from trojax.hand.library import load_hand

  if isinstance(hand, str):
    return load_hand(hand)
  if not isinstance(hand, HandModel):
    raise TrojaxError(f"hand: expected a HandModel or a hand name, got {type(hand).__name__}")
  return hand


def _description(hand: HandModel, description):
  """The HandDescription a HandModel came from: given, or reloaded for library and procedural hands."""
  from trojax.hand.library import LIBRARY, load_description

  if description is not None:
    return description
  m = re.fullmatch(r"procedural_(\d+)", hand.name)
  if hand.name in LIBRARY or m:
    return load_description(hand.name if m is None else f"procedural:{m.group(1)}")[0]
  raise TrojaxError(f"hand {hand.name!r}: not a library or procedural hand; pass description= "
                    f"(the HandDescription it was built from) so its geometry is known")


_SIGNS: dict = {}


def _default_signs(hand: HandModel) -> np.ndarray:
  """closing_signs(hand), computed once per hand object (the dict keeps the hand alive)."""
  if id(hand) not in _SIGNS:
    _SIGNS[id(hand)] = (hand, closing_signs(hand))
  return _SIGNS[id(hand)][1]


def _check_grasps_input(hand: HandModel, T_world_root, q) -> tuple[np.ndarray, np.ndarray]:
  T = np.asarray(T_world_root, dtype=np.float64)
  qs = np.asarray(q, dtype=np.float64)
  if T.ndim != 3 or T.shape[1:] != (4, 4) or T.shape[0] == 0:
    raise TrojaxError(f"T_world_root: expected shape (G, 4, 4) with G >= 1, got {T.shape}")
  if qs.shape != (T.shape[0], hand.num_joints):
    raise TrojaxError(f"q: expected shape ({T.shape[0]}, {hand.num_joints}) for {T.shape[0]} grasps "
                      f"of hand {hand.name!r}, got {qs.shape}")
  for name, a in (("T_world_root", T), ("q", qs)):
    if not np.all(np.isfinite(a)):
      raise TrojaxError(f"{name}: contains NaN or infinite values")
  R = T[:, :3, :3]
  err = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2))
  bad = np.flatnonzero((err > 1e-3) | (np.linalg.det(R) < 0) | (np.abs(T[:, 3] - [0, 0, 0, 1]).max(1) > 1e-9))
  if bad.size:
    raise TrojaxError(f"T_world_root[{bad[0]}]: not a rigid transform (rotation must be orthonormal, det +1)")
  out = (qs < hand.lower - _LIMIT_TOL) | (qs > hand.upper + _LIMIT_TOL)
  if out.any():
    g, j = map(int, np.argwhere(out)[0])
    raise TrojaxError(f"q[{g}, {j}] = {qs[g, j]:.4f} ({hand.joint_names[j]!r}) is outside its limits "
                      f"[{hand.lower[j]:.4f}, {hand.upper[j]:.4f}] ({int(out.sum())} values out of range)")
  return T, np.clip(qs, hand.lower, hand.upper)


def _check_signs(hand: HandModel, signs) -> np.ndarray:
  s = np.asarray(signs)
  if s.shape != (hand.num_joints,) or not np.all(np.isin(s, (-1, 0, 1))):
    raise TrojaxError(f"signs: expected ({hand.num_joints},) values in {{-1, 0, 1}}, got {s!r}")
  return s.astype(np.int32)


def _mat_to_quat(R: np.ndarray) -> np.ndarray:
  """(G,3,3) -> (G,4) wxyz, via MuJoCo (host side)."""
  import mujoco

  out = np.zeros((len(R), 4))
  for g in range(len(R)):
    mujoco.mju_mat2Quat(out[g], np.ascontiguousarray(R[g]).reshape(9))
  return out


# --------------------------------------------------------------------------- compiled runners

_RUNNERS: collections.OrderedDict = collections.OrderedDict()
_MAX_RUNNERS = 8


def _runner(hand, description, scene, protocol, opt, signs, devices=None):
  """The jitted batch function for this (hand, scene, protocol, options, signs, devices),
  cached; the cache holds the hand and scene so their ids stay theirs."""
  key = (id(hand), id(description), id(scene), protocol, opt, tuple(int(s) for s in signs),
         device_key(devices))
  if key not in _RUNNERS:
    sim = build_sim(hand, _description(hand, description), scene, protocol, opt)
    _RUNNERS[key] = (hand, description, scene, make_runner(sim, signs, devices))
    while len(_RUNNERS) > _MAX_RUNNERS:
      _RUNNERS.popitem(last=False)
  _RUNNERS.move_to_end(key)
  return _RUNNERS[key][3]


def make_runner(sim: Sim, signs, devices: tuple | None = None) -> "_Runner":
  """(pos (B,3), quat (B,4), q (B,J)) -> GraspReport (B,), jitted and run in float32; over
  several devices (a tuple from trojax.sim.devices.check_devices) B/n grasps on each."""
  if sim.options.impl == "warp":
    from trojax.sim.check_warp import warp_runner
    return warp_runner(sim, signs, devices)
  from trojax.sim.mjx_import import mjx

  with float32():
    mx = mjx.put_model(sim.model)
    d0 = mjx.make_data(mx)
  one = _one_grasp(sim, np.asarray(signs))
  batched = split(jax.vmap(one, in_axes=(None, None, 0, 0, 0)), devices, (False, False, True, True, True))
  return _Runner(batched, replicate(mx, devices), replicate(d0, devices), len(sim.hand.lower), devices)


class _Runner:
  """The batched check of one model, and its programs compiled ahead of time, per batch size."""

  def __init__(self, batched, mx, d0, num_joints: int, devices: tuple | None = None):
    self.batched, self.mx, self.d0, self.num_joints = batched, mx, d0, num_joints
    self.devices = devices
    self.compiled: dict[int, object] = {}

  def compile(self, batch: int) -> None:
    if batch not in self.compiled:
      at = sharding(self.devices, batched=True)
      f32 = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32, sharding=at)
      with float32():
        self.compiled[batch] = self.batched.lower(self.mx, self.d0, f32(batch, 3), f32(batch, 4),
                                                  f32(batch, self.num_joints)).compile()

  def __call__(self, pos, quat, q):
    run = self.compiled.get(len(pos), self.batched)
    with float32():
      args = [jnp.asarray(a, jnp.float32) for a in (pos, quat, q)]
      return run(self.mx, self.d0, *put_split(args, self.devices))


def _contact(d):
  impl = getattr(d, "_impl", None)
  return impl.contact if impl is not None and hasattr(impl, "contact") else d.contact


def _masks(sim: Sim, ngeom: int):
  def mask(ids):
    m = np.zeros(ngeom, bool)
    m[np.asarray(ids, np.int64)] = True
    return jnp.asarray(m)
  return mask(sim.hand_geoms), mask(sim.arm_geoms), mask(sim.object_geoms), mask(sim.env_geoms)


def _pair_depths(sim: Sim, d):
  """Largest hand-object and hand/arm-environment penetration depths (m, >= 0) in data d."""
  c = _contact(d)
  hand, arm, obj, env = _masks(sim, int(sim.model.ngeom))
  g1, g2 = c.geom[:, 0], c.geom[:, 1]
  hand_obj = (hand[g1] & obj[g2]) | (hand[g2] & obj[g1])
  body = hand | arm
  body_env = (body[g1] & env[g2]) | (body[g2] & env[g1])
  depth = -c.dist

  def deepest(sel):
    return jnp.maximum(jnp.max(jnp.where(sel, depth, -jnp.inf), initial=-jnp.inf), 0.0)
  return deepest(hand_obj), deepest(body_env)


def _touching_geoms(sim: Sim, d):
  """Number of hand geoms within TOUCH of the object."""
  c = _contact(d)
  hand, _, obj, _ = _masks(sim, int(sim.model.ngeom))
  g1, g2 = c.geom[:, 0], c.geom[:, 1]
  near = c.dist < TOUCH
  hit = jnp.zeros(int(sim.model.ngeom), bool)
  hit = hit.at[g1].max(near & hand[g1] & obj[g2]).at[g2].max(near & hand[g2] & obj[g1])
  return jnp.sum(hit).astype(jnp.int32)


def _qpos(sim: Sim, qpos0, q):
  values = joint_values(sim.hand, q)
  return qpos0.at[jnp.asarray(sim.hand_qpos)].set(values[jnp.asarray(sim.hand_links)])


def capped_step(sim: Sim):
  """step(m, d, ctrl (nu,), force (3,)) -> d: one mjx.step with the force on the object's centre
  of mass, then the object's angular speed capped (Isaac Gym's max angular velocity)."""
  from trojax.sim.mjx_import import mjx

  obj, w_max = sim.object_body, sim.options.object_max_angular_velocity
  ang = np.arange(sim.object_dof + 3, sim.object_dof + 6)

  def step(m, d, ctrl, force):
    d = d.replace(ctrl=ctrl, xfrc_applied=d.xfrc_applied.at[obj, :3].set(force))
    d = mjx.step(m, d)
    w = d.qvel[ang]
    # The where keeps the norm's gradient NaN-free at 0.
    speed = jnp.sqrt(jnp.sum(w * w))
    scale = jnp.where(speed > w_max, w_max / jnp.where(speed > 0, speed, 1.0), 1.0)
    return d.replace(qvel=d.qvel.at[ang].set(w * scale))
  return step


def force_report(qpos, travel, pen_obj, pen_env, contacts) -> GraspReport:
  """One grasp's force-protocol report from its final qpos and largest travel (m)."""
  stable = jnp.all(jnp.isfinite(qpos)) & jnp.isfinite(travel)
  ok = travel <= MAX_DISPLACEMENT
  reason = jnp.where(~stable, UNSTABLE, jnp.where(ok, SUCCESS, DISPLACED)).astype(jnp.int32)
  return GraspReport(reason == SUCCESS, travel, pen_obj, pen_env, contacts, reason)


def _one_grasp(sim: Sim, signs: np.ndarray):
  from trojax.sim.mjx_import import mjx

  dt = sim.options.timestep
  n_close, n_phase = int(round(CLOSE_S / dt)), int(round(FORCE_S / dt))
  n_lift = int(round(LIFT_S / dt))
  clutter = sim.protocol == "clutter"
  root, obj = sim.root_body, sim.object_body
  hand = sim.hand

  def one(mx, d0, pos, quat, q):
    m = mx.replace(body_pos=mx.body_pos.at[root].set(pos), body_quat=mx.body_quat.at[root].set(quat))
    start, target = protocol_targets(hand, q, signs)
    d_grasp = mjx.collision(m, mjx.kinematics(m, d0.replace(qpos=_qpos(sim, d0.qpos, q))))
    pen_obj, pen_env = _pair_depths(sim, d_grasp)
    d = d0.replace(qpos=_qpos(sim, d0.qpos, start))
    if clutter:
      return _clutter(m, d, target, pen_obj, pen_env, n_close, n_lift)
    return _force(m, d, target, pen_obj, pen_env, n_close, n_phase)

  step = capped_step(sim)

  def _force(m, d, target, pen_obj, pen_env, n_close, n_phase):
    f = FORCE_PER_KG * sim.object_mass
    forces = np.concatenate([np.zeros((n_close, 3)), np.repeat(_DIRECTIONS * f, n_phase, axis=0)])
    steps = np.arange(len(forces))

    def body(carry, x):
      d, ref, travel, contacts = carry
      i, force = x
      d = step(m, d, target, force)
      p = d.xipos[obj]
      at_close = i == n_close - 1
      ref = jnp.where(at_close, p, ref)
      contacts = jnp.where(at_close, _touching_geoms(sim, d), contacts)
      travel = jnp.where(i >= n_close, jnp.maximum(travel, jnp.linalg.norm(p - ref)), travel)
      return (d, ref, travel, contacts), None

    init = (d, jnp.zeros(3, d.qpos.dtype), jnp.zeros((), d.qpos.dtype), jnp.zeros((), jnp.int32))
    xs = (jnp.asarray(steps, jnp.int32), jnp.asarray(forces, d.qpos.dtype))
    (d, _, travel, contacts), _ = jax.lax.scan(body, init, xs)
    return force_report(d.qpos, travel, pen_obj, pen_env, contacts)

  def _clutter(m, d, target, pen_obj, pen_env, n_close, n_lift):
    lift = np.concatenate([np.zeros(n_close), LIFT * np.arange(1, n_lift + 1) / n_lift])
    steps = np.arange(len(lift))
    zero = jnp.zeros(3, d.qpos.dtype)

    def in_root(d):
      return d.xmat[root].T @ (d.xipos[obj] - d.xpos[root])

    def body(carry, x):
      d, ref_rel, ref_z, contacts = carry
      i, z = x
      ctrl = jnp.concatenate([target.astype(d.ctrl.dtype), jnp.stack([0.0, 0.0, z]).astype(d.ctrl.dtype)])
      d = step(m, d, ctrl, zero)
      at_close = i == n_close - 1
      ref_rel = jnp.where(at_close, in_root(d), ref_rel)
      ref_z = jnp.where(at_close, d.xipos[obj, 2], ref_z)
      contacts = jnp.where(at_close, _touching_geoms(sim, d), contacts)
      return (d, ref_rel, ref_z, contacts), None

    init = (d, zero, jnp.zeros((), d.qpos.dtype), jnp.zeros((), jnp.int32))
    xs = (jnp.asarray(steps, jnp.int32), jnp.asarray(lift, d.qpos.dtype))
    (d, ref_rel, ref_z, contacts), _ = jax.lax.scan(body, init, xs)
    moved = jnp.linalg.norm(in_root(d) - ref_rel)
    rise = d.xipos[obj, 2] - ref_z
    stable = jnp.all(jnp.isfinite(d.qpos)) & jnp.isfinite(moved)
    reason = jnp.select(
        [pen_env > MAX_PEN_ENV, pen_obj > MAX_PEN_OBJECT, ~stable, rise < MIN_RISE, moved > MAX_DISPLACEMENT],
        [PENETRATION_ENV, PENETRATION_OBJECT, UNSTABLE, NOT_LIFTED, MOVED_IN_HAND], SUCCESS).astype(jnp.int32)
    return GraspReport(reason == SUCCESS, moved, pen_obj, pen_env, contacts, reason)

  return one


# --------------------------------------------------------------------------- C MuJoCo reference


def reference_check(sim: Sim, signs, T_world_root, q) -> dict:
  """The same protocol for one grasp in C MuJoCo (float64, host loop): an independent check of
  the MJX path and the first place to look when MJX gives NaNs (STACK.md). Returns the
  GraspReport fields as Python numbers."""
  args = _reference_inputs(sim, signs, np.asarray(T_world_root)[None], np.asarray(q)[None])
  return _reference_run(*_grasp(args, 0))


def _reference_inputs(sim: Sim, signs, T, q):
  """What _reference_run needs, computed on the host for G grasps: (the Sim without its hand and
  scene (picklable, no jax), J, T (G,4,4), link joint values at q and at the start (G,L), the
  drive targets (G,J))."""
  hand = sim.hand
  start, target = protocol_targets(hand, np.asarray(q, np.float64), np.asarray(signs))
  values = jax.vmap(lambda v: joint_values(hand, v))
  host = dataclasses.replace(sim, hand=None, scene=None)
  return (host, hand.num_joints, np.asarray(T, np.float64), np.asarray(values(jnp.asarray(q)), np.float64),
          np.asarray(values(jnp.asarray(start)), np.float64), np.asarray(target, np.float64))


def _grasp(args, g: int) -> tuple:
  """Grasp g's arguments from a batch (shared0, shared1, *per-grasp arrays)."""
  host, shared, *per_grasp = args
  return (host, shared, *(a[g] for a in per_grasp))


def _reference_run(sim: Sim, num_joints: int, T, v_grasp, v_start, target) -> dict:
  """reference_check's loop; numpy and mujoco only, so a worker process runs it without jax."""
  import copy

  import mujoco

  m = copy.copy(sim.model)
  m.body_pos[sim.root_body] = T[:3, 3]
  m.body_quat[sim.root_body] = _mat_to_quat(T[None, :3, :3])[0]
  d = mujoco.MjData(m)

  def set_q(values):
    d.qpos[sim.hand_qpos] = values[sim.hand_links]

  def depths():
    hand_g, arm_g, obj_g, env_g = (set(map(int, g)) for g in
                                   (sim.hand_geoms, sim.arm_geoms, sim.object_geoms, sim.env_geoms))
    po = pe = 0.0
    touching = set()
    for c in d.contact[:d.ncon]:
      g = {int(c.geom1), int(c.geom2)}
      if g & hand_g and g & obj_g:
        po = max(po, -c.dist)
        if c.dist < TOUCH:
          touching |= g & hand_g
      if g & (hand_g | arm_g) and g & env_g:
        pe = max(pe, -c.dist)
    return po, pe, len(touching)

  set_q(v_grasp)
  mujoco.mj_forward(m, d)
  pen_obj, pen_env, _ = depths()
  mujoco.mj_resetData(m, d)
  set_q(v_start)
  dt = sim.options.timestep
  n_close, n_phase = int(round(CLOSE_S / dt)), int(round(FORCE_S / dt))
  obj, root = sim.object_body, sim.root_body
  d.ctrl[:num_joints] = target
  ang = slice(sim.object_dof + 3, sim.object_dof + 6)

  def step():
    mujoco.mj_step(m, d)
    speed = float(np.linalg.norm(d.qvel[ang]))
    if speed > sim.options.object_max_angular_velocity:
      d.qvel[ang] *= sim.options.object_max_angular_velocity / speed

  for _ in range(n_close):
    step()
  contacts = depths()[2]
  ref = d.xipos[obj].copy()
  if sim.protocol == "force":
    travel, by_pull = 0.0, []
    for k in range(6):
      d.xfrc_applied[obj, :3] = _DIRECTIONS[k] * FORCE_PER_KG * sim.object_mass
      for _ in range(n_phase):
        step()
        travel = max(travel, float(np.linalg.norm(d.xipos[obj] - ref)))
      by_pull.append(travel)
    ok = np.isfinite(travel) and travel <= MAX_DISPLACEMENT
    reason = SUCCESS if ok else (DISPLACED if np.isfinite(travel) else UNSTABLE)
    # travel_by_pull (the largest travel so far, after each pull) is not in the GraspReport: it
    # says after which pull a grasp had already failed (experiments/early_exit.py).
    return dict(success=ok, displacement=travel, penetration_object=pen_obj,
                penetration_env=pen_env, contacts=contacts, reason=reason, travel_by_pull=by_pull,
                timers=_timers(d))
  rel = d.xmat[root].reshape(3, 3).T @ (d.xipos[obj] - d.xpos[root])
  z0 = float(d.xipos[obj, 2])
  n_lift = int(round(LIFT_S / dt))
  for k in range(1, n_lift + 1):
    d.ctrl[num_joints:] = (0.0, 0.0, LIFT * k / n_lift)
    step()
  moved = float(np.linalg.norm(d.xmat[root].reshape(3, 3).T @ (d.xipos[obj] - d.xpos[root]) - rel))
  rise = float(d.xipos[obj, 2]) - z0
  checks = [(pen_env > MAX_PEN_ENV, PENETRATION_ENV), (pen_obj > MAX_PEN_OBJECT, PENETRATION_OBJECT),
            (not np.isfinite(moved), UNSTABLE), (rise < MIN_RISE, NOT_LIFTED),
            (moved > MAX_DISPLACEMENT, MOVED_IN_HAND)]
  reason = next((r for bad, r in checks if bad), SUCCESS)
  return dict(success=reason == SUCCESS, displacement=moved, penetration_object=pen_obj,
              penetration_env=pen_env, contacts=contacts, reason=reason, timers=_timers(d))


def _timers(d) -> dict:
  """MuJoCo's stage timers over the protocol's steps ({"STEP": (total, count), "POS_COLLISION":
  ...}), in the units of the mjcb_time callback; all zero unless one is set
  (experiments/step_cost.py sets one)."""
  import mujoco

  return {name.removeprefix("mjTIMER_"): (float(d.timer[int(t)].duration), int(d.timer[int(t)].number))
          for name, t in mujoco.mjtTimer.__members__.items() if name != "mjNTIMER"}
