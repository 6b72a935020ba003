"""The force check on MJX's warp implementation (MuJoCo Warp): `SimOptions(impl="warp")`.

The same protocol, model and outputs as trojax.sim.check's JAX path; what differs is how a grasp
enters the batch. MuJoCo Warp batches Data over worlds but shares one Model, while the JAX path
puts each grasp's wrist pose into the model (the root body's pose). The force protocol has no
gravity and no environment, so its physics does not depend on where the world frame is: here the
hand's root stays at the origin and each grasp moves the object instead, to its pose in the root
frame (inv(T_world_root) @ T_world_object, in the free joint's qpos), with the six world-axis
pulls turned into that frame (R_world_root^T f). The travel, a distance, is the same in either
frame. Only the force protocol runs here: the clutter protocol has gravity and a fixed
environment, so its grasps cannot be moved into one frame.

The contact queries (penetration at the grasp, hand geoms touching at the end of closing) run on
MJX's JAX collision of the same model: MuJoCo Warp keeps contacts in one buffer for all worlds,
and the two queries per grasp cost nothing beside its 1400 steps. They run QUERY_CHUNK grasps at a
time (lax.map), after the steps: JAX's convex collision needs 2.4-2.6 MB a world of scratch
(Allegro against bench_sim's mesh, 23 pairs; an H100's allocation, a CPU's plan), so vmapped over
a whole batch it was the program's peak memory, 80 GB at 32,768 grasps, past an H100's
(2026-12-25). Chunked, the program's scratch at 32,768 grasps is 2.96 GiB in an H200's plan,
against 74.90 (experiments/sim_memory.py).

Capacity: MuJoCo Warp allocates contacts for all worlds at once (`naconmax`, one pool) and
constraint rows per world (`njmax`). By default both are sized from the model's contact pairs
(CONTACTS_PER_PAIR each), which no grasp approaches: Shadow against bench_sim's mesh has 21
pairs, so 84 contacts and about 400 rows a world, where C MuJoCo's peaks over bench_sim's 32
grasps are 10 contacts and 30 rows (experiments/warp_capacity.py, 2026-12-22).
`SimOptions.warp_contacts` sets a number of contacts a world instead (rows follow from it), for
memory at large batches: on the H100 (2026-12-22, 4096 Shadow grasps) 24 and 48 a world ran as
fast as 84 (1,702 and 1,682 grasps/s against 1,667) with the same outcomes, so the allocation is
not what bounds the speed. Contacts beyond it are dropped (MuJoCo Warp warns of the overflow),
which changes the physics: choose it from warp_capacity's peaks with a margin.

Graphs: inside the check's lax.scan MJX calls MuJoCo Warp once a step through a JAX FFI call,
which by default on a GPU lets Warp capture the step as a CUDA graph and replay it while the
buffers' addresses match (GraphMode.WARP; JAX on the CPU). At 4096 Shadow grasps a step costs
about 0.9 ms besides 0.2 us a world (H100, 2026-12-22). `SimOptions.warp_graph` picks another
mode (e.g. "WARP_STAGED": fixed staging buffers, so one graph replays whatever XLA's loop does),
for bench_sim to compare.

Early exit (`SimOptions.early_exit`): the protocol succeeds only if the object's largest travel
over all six pulls stays within MAX_DISPLACEMENT, so a grasp past it after some pull has failed
for good. With the option on, the batch is closed and pulled once in one program, then the grasps
still within it are carried into a smaller batch (`survivor_batch`: a power of two or a multiple
of an eighth of the batch, one program each size) and pulled the other five times in one more
program. Successes, reasons and every other field come out as without it, except for the failed
grasps. Their `displacement` is the travel when they were dropped, which is already past the
limit. A grasp that would later have gone non-finite reads DISPLACED rather than UNSTABLE. In C
MuJoCo nearly every failing grasp has failed by the end of the first pull (pulls 2-6 drop at most
8 in 100; experiments/early_exit.py, 2026-12-22). One exit there, not one a pull: on a GPU,
dropping grasps after every pull, five calls, gave 1.11x on Allegro (H100) and 1.00x on Shadow
(H200) against the 1.4x that the work left predicted, the gap a cost a call (docs/BENCHMARKS.md,
2026-12-23). This one-exit form gave 1.22x on Allegro and 1.12x on Shadow at 16,384 grasps
(H200, 2026-12-24); `WarpRunner.last_calls` records each call's size and seconds.

Several devices (`check_grasps(..., devices=N)`, trojax.sim.devices): each program (the whole
protocol, and early exit's closed-and-pulled-once and the-other-pulls) runs inside shard_map,
B/n worlds a device, each device stepping its own replicated copy of a Data sized for its share
(`_data`: contacts for B/n worlds). Early exit gathers the survivors on the host after the first pull as
on one device, and pads their batch up to a multiple of the device count. On 2 forced CPU devices
both paths give the one-device reports (tests/test_sim_warp.py; the whole protocol by hand).

The warp package (warp-lang, the `warp` extra) compiles its kernels on first use, for the GPU
or, through LLVM, for the CPU (cached in ~/.cache/warp).
"""

from __future__ import annotations

import time
import typing

import jax
import jax.numpy as jnp
import numpy as np

from trojax.errors import TrojaxError
from trojax.sim.build import Sim
from trojax.sim.check import (_DIRECTIONS, CLOSE_S, FORCE_PER_KG, FORCE_S, MAX_DISPLACEMENT, GraspReport,
                              _mat_to_quat, _pair_depths, _qpos, _touching_geoms, capped_step, float32,
                              force_report)
from trojax.sim.closing import protocol_targets
from trojax.sim.devices import count, padded, put_split, replicate, sharding, split

CONTACTS_PER_PAIR = 4  # contact points MuJoCo Warp may report for one convex pair (multi-contact)
# What a step reads of the one before (the rest of Data it recomputes): a grasp's state between pulls.
STATE = ("qpos", "qvel", "act", "qacc_warmstart", "time")
QUERY_CHUNK = 1024  # grasps a contact query runs at once: its scratch is ~2.4 MB a grasp


class Pulled(typing.NamedTuple):
  """One grasp after some pulls: its state (STATE's arrays) and what the next pulls need."""

  state: tuple
  ref: jax.Array  # (3,) the object's centre after closing
  travel: jax.Array  # () largest travel so far, m
  target: jax.Array  # (J,) drive targets
  R_root_world: jax.Array  # (3,3)


def warp_runner(sim: Sim, signs, devices: tuple | None = None) -> "WarpRunner":
  """(pos (B,3), quat (B,4), q (B,J)) -> GraspReport (B,), as check.make_runner's, on MuJoCo Warp;
  over several devices (trojax.sim.devices) B/n worlds on each."""
  from trojax.sim.mjx_import import mjx

  if sim.protocol != "force":
    raise TrojaxError(f"SimOptions.impl='warp': only protocol='force' runs on MuJoCo Warp "
                      f"(got {sim.protocol!r}); use impl='jax' (trojax.sim.check_warp)")
  warp = _import_warp()
  graph = sim.options.warp_graph
  kw = {} if graph is None else {"graph_mode": warp.JaxCallableGraphMode[graph]}
  with float32():
    mj = mjx.put_model(sim.model)  # the JAX model, for the contact queries
    dj = mjx.make_data(mj)
    mw = _quiet_iteration_caps(mjx.put_model(sim.model, impl="warp", **kw))
  whole, first, more, queries = _one_grasp(sim, np.asarray(signs), mj)
  steps_args = (None, None, 0, 0, 0, 0)  # (mw, dw) shared, the grasps batched

  def queried(obj_pos, obj_quat, q, qpos_closed, dj):
    """(pen_obj, pen_env, contacts) (B,) each, QUERY_CHUNK grasps at a time."""
    return jax.lax.map(lambda a: queries(dj, *a), (obj_pos, obj_quat, q, qpos_closed),
                       batch_size=QUERY_CHUNK)

  def whole_b(mw, dw, dj, obj_pos, obj_quat, R_root_world, q):
    qpos, travel, qpos_closed = jax.vmap(whole, in_axes=steps_args)(mw, dw, obj_pos, obj_quat,
                                                                     R_root_world, q)
    found = queried(obj_pos, obj_quat, q, qpos_closed, dj)
    return jax.vmap(force_report)(qpos, travel, *found)

  def first_b(mw, dw, dj, obj_pos, obj_quat, R_root_world, q):
    """(Pulled (B,...), the queries (B,) each): the grasps after closing and pull 1."""
    p, qpos_closed = jax.vmap(first, in_axes=steps_args)(mw, dw, obj_pos, obj_quat, R_root_world, q)
    return p, queried(obj_pos, obj_quat, q, qpos_closed, dj)

  grasps = (False, False, False, True, True, True, True)  # (mw, dw, dj) shared, the grasps split
  return WarpRunner(sim, split(whole_b, devices, grasps), replicate(mw, devices), replicate(dj, devices),
                    split(first_b, devices, grasps),
                    split(jax.vmap(more, in_axes=(None, None, 0)), devices, (False, False, True)), devices)


def _quiet_iteration_caps(mw):
  """mw without MuJoCo Warp's per-step notices that a world's solver or line search stopped at its
  iteration cap. The protocol caps both at 10 on purpose (Isaac Gym's settings; C MuJoCo's
  outcomes need no more, experiments/solver_iterations.py), and with elliptic cones some world
  reaches a cap in most steps: hundreds of lines a call. Overflows that drop contacts or
  constraint rows, which change the physics, still print."""
  from mujoco.mjx.third_party import mujoco_warp as mjw

  caps = int(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
  return mw.tree_replace({"opt._impl.warn_overflow": int(mw.opt._impl.warn_overflow) & ~caps})


def _import_warp():
  try:
    import warp
  except ImportError:
    raise TrojaxError("SimOptions.impl='warp' needs the warp package: pip install 'trojax[warp]' "
                      "(warp-lang, the version mujoco-mjx names)") from None
  warp.config.log_level = max(warp.config.log_level, warp.LOG_WARNING)  # no line per kernel module loaded
  return warp


class WarpRunner:
  """The batched warp check of one model; one Data (and program) per batch size."""

  def __init__(self, sim: Sim, batched, mw, dj, first=None, more=None, devices: tuple | None = None):
    self.sim, self.batched, self.mw, self.dj = sim, batched, mw, dj
    self.first, self.more = first, more  # SimOptions.early_exit's programs
    self.devices = devices
    self.data: dict[int, object] = {}
    self.compiled: dict[int, object] = {}
    # early exit's last check, call by call: (worlds, seconds including the copy back) of close +
    # pull 1, then of pulls 2-6 on the survivors; what experiments/bench_sim.py reports
    self.last_calls: list[tuple[int, float]] = []

  def _data(self, batch: int):
    """Warp Data for a call of `batch` worlds, sized for one device's share of them (each device
    runs B/n worlds against its copy): contacts for every pair of every world (or
    SimOptions.warp_contacts a world), and rows for all of them (pyramidal cones need
    2 (condim - 1) = 4 per contact), the equalities and limits."""
    from trojax.sim.mjx_import import mjx

    if batch not in self.data:
      worlds = batch // count(self.devices)
      m = self.sim.model
      per_world = self.sim.options.warp_contacts or max(1, int(m.npair)) * CONTACTS_PER_PAIR
      njmax = 4 * per_world + 6 * int(m.neq) + int(m.njnt)
      with float32():
        dw = mjx.make_data(m, impl="warp", naconmax=worlds * per_world, njmax=njmax)
      self.data[batch] = replicate(dw, self.devices)
    return self.data[batch]

  def compile(self, batch: int) -> None:
    if batch not in self.compiled:
      at = sharding(self.devices, batched=True)
      f32 = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32, sharding=at)
      J = self.sim.hand.num_joints
      with float32():
        self.compiled[batch] = self.batched.lower(
            self.mw, self._data(batch), self.dj, f32(batch, 3), f32(batch, 4), f32(batch, 3, 3),
            f32(batch, J)).compile()

  def __call__(self, pos, quat, q):
    obj_pos, obj_quat, R_root_world = object_in_root(self.sim, np.asarray(pos), np.asarray(quat))
    run = self.compiled.get(len(pos), self.batched)
    with float32():
      args = put_split([jnp.asarray(a, jnp.float32) for a in (obj_pos, obj_quat, R_root_world, q)],
                       self.devices)
      if self.sim.options.early_exit:
        return self._exit_after_first_pull(args)
      return run(self.mw, self._data(len(pos)), self.dj, *args)

  def _exit_after_first_pull(self, args) -> GraspReport:
    """Close and pull once, then pull the other five times only the grasps still within
    MAX_DISPLACEMENT, gathered into a batch of `survivor_batch` worlds (padded with copies), in
    one call."""
    B = len(args[0])
    t0 = time.perf_counter()
    # Pulled of (B,...) arrays; the queries (pen_obj, pen_env, contacts) are final already
    at, found = jax.device_get(self.first(self.mw, self._data(B), self.dj, *args))
    self.last_calls = [(B, time.perf_counter() - t0)]
    alive = np.flatnonzero(at.travel <= MAX_DISPLACEMENT)  # NaN is past it too
    if alive.size:
      n = survivor_batch(alive.size, B, self.devices)
      idx = np.concatenate([alive, np.full(n - alive.size, alive[-1])])
      carried = put_split(jax.tree.map(lambda x: x[idx], at), self.devices)
      t0 = time.perf_counter()
      out = jax.device_get(self.more(self.mw, self._data(n), carried))
      self.last_calls.append((n, time.perf_counter() - t0))
      at = jax.tree.map(lambda x, y: _put(x, alive, y[:alive.size]), at, out)
    qpos = at.state[STATE.index("qpos")]
    return jax.vmap(force_report)(*map(jnp.asarray, (qpos, at.travel, *found)))


def object_in_root(sim: Sim, pos: np.ndarray, quat: np.ndarray):
  """Wrist poses (B,3) + (B,4 wxyz) -> the object's pose in each root frame (pos (B,3), quat
  (B,4)) and R_root_world (B,3,3), on the host in float64."""
  import mujoco

  B = len(pos)
  R_wr = np.zeros((B, 9))
  for b in range(B):
    mujoco.mju_quat2Mat(R_wr[b], np.asarray(quat[b], np.float64))
  R_rw = R_wr.reshape(B, 3, 3).transpose(0, 2, 1)
  T_wo = np.asarray(sim.scene.T_world_object, np.float64)
  p = np.einsum("bij,bj->bi", R_rw, T_wo[:3, 3] - pos)
  return p, _mat_to_quat(R_rw @ T_wo[:3, :3]), R_rw


def survivor_batch(alive: int, batch: int, devices: tuple | None = None) -> int:
  """The batch early exit carries `alive` of `batch` grasps on in: the smallest of the next power
  of two, the next multiple of batch / 8 and batch itself, so padding wastes under half the
  survivors' work when few remain and under an eighth of the first batch's when many do, and at
  most log2(batch / 8) + 9 sizes compile; then a multiple of the device count."""
  eighth = max(1, -(-batch // 8))
  return padded(min(1 << (alive - 1).bit_length(), -(-alive // eighth) * eighth, batch), devices)


def _put(x: np.ndarray, rows: np.ndarray, values: np.ndarray) -> np.ndarray:
  x = np.array(x)
  x[rows] = values
  return x


def _one_grasp(sim: Sim, signs: np.ndarray, mj):
  """(whole, first, more, queries), one grasp each (warp_runner vmaps the first three and maps
  the last in chunks):
  whole(mw, dw, obj_pos (3,), obj_quat (4,), R_root_world (3,3), q (J,)) -> (qpos, travel,
    qpos after closing): closed 1 s, then pulled along the six world axes 1 s each;
  first(the same) -> (Pulled, qpos after closing): closed and pulled along +x;
  more(mw, dw, Pulled) -> Pulled: the first's state pulled the other five times;
  queries(dj, obj_pos, obj_quat, q, qpos after closing) -> (pen_obj, pen_env, contacts): the
    penetrations at the grasp as given and the hand geoms touching the object once closed."""
  from trojax.sim.mjx_import import mjx

  dt = sim.options.timestep
  n_close, n_phase = int(round(CLOSE_S / dt)), int(round(FORCE_S / dt))
  obj, oq = sim.object_body, sim.object_qpos
  step = capped_step(sim)
  pulls = _DIRECTIONS * FORCE_PER_KG * sim.object_mass  # (6,3) in the world

  def contacts_at(dj, qpos):
    return mjx.collision(mj, mjx.kinematics(mj, dj.replace(qpos=qpos)))

  def posed(qpos, values, obj_pos, obj_quat):
    qpos = _qpos(sim, qpos, values)
    return qpos.at[oq:oq + 3].set(obj_pos).at[oq + 3:oq + 7].set(obj_quat)

  def queries(dj, obj_pos, obj_quat, q, qpos_closed):
    pen_obj, pen_env = _pair_depths(sim, contacts_at(dj, posed(dj.qpos, q, obj_pos, obj_quat)))
    return pen_obj, pen_env, _touching_geoms(sim, contacts_at(dj, qpos_closed))

  def pull(mw, d, travel, ref, target, R_root_world, f_world):
    def body(carry, _):
      d, travel = carry
      d = step(mw, d, target, R_root_world @ f_world)
      return (d, jnp.maximum(travel, jnp.linalg.norm(d.xipos[obj] - ref))), None
    return jax.lax.scan(body, (d, travel), None, length=n_phase)[0]

  def closed(mw, dw, obj_pos, obj_quat, R_root_world, q):
    """(d after closing and the first pull, Pulled without its state, qpos after closing)."""
    start, target = protocol_targets(sim.hand, q, signs)
    zero = jnp.zeros(3, dw.qpos.dtype)
    d, _ = jax.lax.scan(lambda d, _: (step(mw, d, target, zero), None),
                        dw.replace(qpos=posed(dw.qpos, start, obj_pos, obj_quat)), None, length=n_close)
    ref, qpos_closed = d.xipos[obj], d.qpos
    d, travel = pull(mw, d, jnp.zeros((), dw.qpos.dtype), ref, target, R_root_world,
                     jnp.asarray(pulls[0], dw.qpos.dtype))
    return d, Pulled((), ref, travel, target, R_root_world), qpos_closed

  def the_other_pulls(mw, d, p: Pulled):
    """(d, travel) after pulls 2-6, from d after the first."""
    return jax.lax.scan(lambda c, f: (pull(mw, *c, p.ref, p.target, p.R_root_world, f), None),
                        (d, p.travel), jnp.asarray(pulls[1:], d.qpos.dtype))[0]

  def whole(mw, dw, obj_pos, obj_quat, R_root_world, q):
    d, p, qpos_closed = closed(mw, dw, obj_pos, obj_quat, R_root_world, q)
    d, travel = the_other_pulls(mw, d, p)
    return d.qpos, travel, qpos_closed

  def first(mw, dw, obj_pos, obj_quat, R_root_world, q):
    d, p, qpos_closed = closed(mw, dw, obj_pos, obj_quat, R_root_world, q)
    return p._replace(state=tuple(getattr(d, k) for k in STATE)), qpos_closed

  def more(mw, dw, p: Pulled):
    d, travel = the_other_pulls(mw, dw.replace(**dict(zip(STATE, p.state))), p)
    return p._replace(state=tuple(getattr(d, k) for k in STATE), travel=travel)

  return whole, first, more, queries
