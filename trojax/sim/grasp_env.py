"""The stage-1 grasping environment (supplementary B.1): a brax `Env` stepping `mjx.step`.

A floating hand grasps a floating object, then lifts it against its weight and holds it through a
push. One environment = one hand, one object subset, one grasp type; `GraspEnv.reset` draws an
object of the subset and an approach pose, `step` takes a 6-D wrist motion and joint targets.

Model (one MJCF for the whole subset, built on trojax.sim.build's hand):
* The world is the hand's starting frame. The hand root hangs from a `wrist` body with three
  slides (world x, y, z) and three hinges about the palm's axes through the palm centre, each with
  a position actuator (kp = M omega^2, kv = 2 M omega, M the joint-space inertia there, omega =
  WRIST_OMEGA: critically damped, no gravity to fight). The fingers are trojax.sim.build's.
* The approach: instead of moving the hand to a sampled pose around the object, the object is put
  at the inverse pose in front of the hand, so the wrist joints start at zero (no gimbal lock) and
  "world up" for the lift is the object's +z expressed in this frame. The approach faces the
  object's centre with a palm point, EnvConfig.aim: the palm centre, or "calibrate": the
  candidate toward the fingers whose closing prior (zero actions) holds most, found by one
  rollout per hand (`calibrated_aim`; Schunk SVH's prior is 0% at its palm centre, 44% at 7.4
  cm toward the fingers). Gravity is off; the lifting phase applies the object's weight m g
  along -up as an external force and raises the wrist along +up, which is the same physics for
  a gravity-compensated hand.
* While grasping, the floating object is held by a soft fixture: its velocity decays at
  HOLD_DAMPING = 20/s (a 50 ms time constant), so a finger touching first nudges it instead of
  sending it drifting off in zero gravity; the fixture lets go when lifting starts.
* One object body carries a box, a sphere and a capsule geom; each environment gives the active
  one its size and parks the other two 10 m away (MJX cannot swap meshes inside a vmap, but geom
  sizes, positions, the body's mass and inertia are per-environment model fields, set by
  `mx.replace` inside the vmapped step as trojax.sim.check sets the wrist pose). Only the
  GRASP_KINDS of trojax.data.objects are graspable here for that reason. The solver's
  per-body inverse-weight estimates stay those of the compiled placeholder (the subset's median
  object): they scale constraint softness, not the dynamics.

Episode (control step = SUBSTEPS x 5 ms = 40 ms): GRASP_STEPS steps of grasping (wrist target +=
WRIST_SCALE x action[:6], clipped to WRIST_RANGE; fingers: a residual policy on a closing
schedule, target = open start + f (closing limit - open start) along trojax.sim.closing's
directions with f = clip(schedule(t) + RESIDUAL x action, 0, 1) and the schedule rising linearly
from 0 to 1 by the grasping phase's second-to-last step; joints without a closing direction sit
at mid-range +- half their range), then LIFT_STEPS of lifting: fingers hold their last targets, the wrist
rises LIFT_HEIGHT along +up, the weight acts, and for the last PUSH_STEPS a push of PUSH x m g
pulls sideways (a random direction perpendicular to up). Success: the object's centre, in the
root frame, ends within MAX_SLIP of where it was when grasping ended, and it rose at least half
the lift. The grasp saved is the state at the end of lifting, before the push (SAVE_STEP): T_object_root
and the joint values, the fingers settled on the object against its weight.

The closing schedule is the grasp prior that makes a short PPO run useful: closing every finger
on it with the wrist still already holds about a third of the tiny set's objects (procedural:1),
and the policy learns where to put the wrist and how to shape each finger around that.

Observation (all in the palm frame, scaled to O(1)): joint values, velocities and targets
(normalised), wrist joints, object position / 6-D rotation / velocity, each contact link's
nearest distance to the object cloud, the palm's, the lift direction, the object's kind and
size, and the episode phase. Sizes are static properties (brax's default would run `reset`
un-jitted to find them).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from trojax import se3
from trojax.data import objects as objects_lib
from trojax.data import rewards
from trojax.errors import TrojaxError
from trojax.sim.build import SimOptions, _f, _hand_xml, _kept_links, _Xml
from trojax.sim.closing import OPEN_FRACTION, closing_signs

SUBSTEPS = 8
GRASP_STEPS = 12
LIFT_STEPS = 6
PUSH_STEPS = 3
LIFT_HEIGHT = 0.04  # m
PUSH = 0.5  # x the object's weight
# The grasp saved: the state after lifting, before the push. At the end of grasping the fingers
# are still closing onto their targets (3-8 mm short of the object for procedural:1), and that
# snapshot, reopened and reclosed by the force protocol, held 14 of 181 tiny-preset grasps (C
# MuJoCo); the lifted state, settled against the weight, held 31 of 183 (23 also within the
# clutter protocol's 5 mm object penetration); the state after the push 38 of 179 (15).
SAVE_STEP = GRASP_STEPS + LIFT_STEPS - PUSH_STEPS - 1
MAX_SLIP = 0.02  # m
WRIST_SCALE = (0.004, 0.004, 0.004, 0.04, 0.04, 0.04)  # m, rad per control step at |action| = 1
WRIST_RANGE = (0.10, 0.10, 0.10, 0.8, 0.8, 0.8)
WRIST_OMEGA = 40.0  # rad/s
GRAVITY = 9.81
STANDOFF = 0.015  # m between the palm's geometry and the object's hull at the start
APPROACHES = 64  # approach poses per object
CLOUD = 256  # object cloud points for the distance terms
LINK_POINTS = 16  # contact points per link
PARK = 10.0  # m
DBAR_MAX = 0.2  # m: distance terms saturate here
RESIDUAL = 0.3  # finger actions move the closing fraction by up to this much off the schedule
HOLD_DAMPING = 20.0  # 1/s: the object's velocity decays at this rate while grasping
KIND_INDEX = {k: i for i, k in enumerate(objects_lib.GRASP_KINDS)}
AIM_FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25)  # candidate aims, x the open fingers' centroid


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  grasp_type: str = "power"  # or "precision"
  rewards: rewards.RewardConfig = rewards.RewardConfig()
  approaches: int = APPROACHES
  standoff: float = STANDOFF
  seed: int = 0
  # The palm-frame point (on the palm plane) that faces the object's centre at the start, or
  # "calibrate": the one of AIM_FRACTIONS x the open fingers' centroid whose closing prior holds
  # most (`calibrated_aim`). The palm centre (the default) suits Barrett and procedural hands; on
  # Allegro, Shadow and Schunk SVH the closing fingers then land beside the object (closing prior
  # 31%, 31%, 0% there against 94%, 78%, 44% 4-7 cm toward the fingers: docs/BENCHMARKS.md).
  aim: tuple[float, float, float] | str = (0.0, 0.0, 0.0)
  calibrate_envs: int = 64  # zero-action episodes per candidate aim
  # Pyramidal cones: 4.2x cheaper per step than the check's elliptic ones (Allegro, 128 envs, CPU)
  # and softer in friction, so a grasp that holds here errs on the side of holding in the check.
  sim: SimOptions = SimOptions(iterations=4, ls_iterations=4, cone="pyramidal", impratio=1.0)


_TABLES: dict = {}


def _object_table(ids: tuple[str, ...], hand, cfg: EnvConfig) -> dict[str, np.ndarray]:
  """Per object (O,...): kind, MuJoCo geom size, mass, principal inertia, cloud, approach poses
  (cached per hand, subset and approach settings: both grasp types' envs share one table)."""
  key = (id(hand), ids, cfg.approaches, cfg.standoff, cfg.seed)
  if key not in _TABLES:
    _TABLES[key] = (hand, _make_table(ids, hand, cfg))
  return _TABLES[key][1]


def _make_table(ids: tuple[str, ...], hand, cfg: EnvConfig) -> dict[str, np.ndarray]:
  from trojax.scene.scene import Scene
  from trojax.sim.grasps import approach_grasps

  rows = []
  for k, oid in enumerate(ids):
    kind, p = objects_lib.parse(oid)
    if kind not in KIND_INDEX:
      raise TrojaxError(f"objects: {oid!r} is a {kind}; the grasping environment takes only "
                        f"{objects_lib.GRASP_KINDS} (one model serves a subset through geom sizes)")
    size = {"box": lambda: np.asarray(p) / 2, "sphere": lambda: np.array([p[0], 0, 0]),
            "capsule": lambda: np.array([p[0], p[1] / 2, 0])}[kind]()
    obj = objects_lib.scene_object(oid)
    I = obj.inertia
    if np.abs(I - np.diag(np.diag(I))).max() > 1e-6 * np.abs(I).max() or np.linalg.norm(obj.com) > 1e-6:
      raise TrojaxError(f"objects: {oid!r} is not centred and axis-aligned as a primitive must be")
    import trimesh

    pts, _ = trimesh.sample.sample_surface(obj.mesh, CLOUD, seed=k)
    scene = Scene.single(obj)
    T, _ = approach_grasps(hand, scene, cfg.approaches, seed=cfg.seed * 1000 + k,
                           standoff=cfg.standoff, close=False)
    rows.append(dict(kind=KIND_INDEX[kind], size=size, mass=obj.mass, inertia=np.diag(I),
                     radius=float(np.linalg.norm(obj.mesh.extents) / 2), cloud=pts,
                     T_object_root=T))
  return {k: np.stack([np.asarray(r[k]) for r in rows]) for k in rows[0]}


def _mjcf(hand, desc, table, opt: SimOptions) -> str:
  x = _Xml()
  body = _hand_xml(x, hand, desc, opt, arm="", gravcomp=False)
  kept = _kept_links(hand, desc)
  hand_geoms = [f"h{i}_{k}" for i in kept for k in range(len(desc.geometry.get(hand.link_names[i], ())))]
  med = int(np.argsort(table["mass"])[len(table["mass"]) // 2])
  m, I = table["mass"][med], table["inertia"][med]
  # Pairs only with the kinds the subset holds: MJX computes every listed pair every substep, so a
  # parked geom with pairs costs as much as the active one (Allegro, CPU: 1.9x per step for 3 kinds).
  present = sorted(set(int(k) for k in table["kind"]))
  obj_geoms = [f"obj_{objects_lib.GRASP_KINDS[k]}" for k in present]
  for h in hand_geoms:
    for o in obj_geoms:
      x.pair(h, o, opt.object_friction, opt)
  P = hand.T_root_palm
  wrist = (['<joint name="wrist_x" type="slide" axis="1 0 0"/>', '<joint name="wrist_y" type="slide" axis="0 1 0"/>',
            '<joint name="wrist_z" type="slide" axis="0 0 1"/>']
           + [f'<joint name="wrist_r{a}" type="hinge" pos="{_f(*P[:3, 3])}" axis="{_f(*P[:3, k])}"/>'
              for k, a in enumerate("xyz")])
  inner = "\n".join("  " + l for l in body.splitlines())
  act = list(x.actuators) + [f'<position name="act_wrist_{n}" joint="wrist_{n}" kp="{{KP{n}}}" kv="{{KV{n}}}"/>'
                             for n in ("x", "y", "z", "rx", "ry", "rz")]
  return (
      '<mujoco model="trojax_grasp_env">\n'
      '  <compiler angle="radian" autolimits="true" boundmass="1e-5" boundinertia="1e-10"/>\n'
      f'  <option timestep="{_f(opt.timestep)}" integrator="implicitfast" cone="{opt.cone}" solver="Newton" '
      f'iterations="{opt.iterations}" ls_iterations="{opt.ls_iterations}" impratio="{_f(opt.impratio)}" gravity="0 0 0"/>\n'
      '  <default><geom contype="0" conaffinity="0" condim="3"/></default>\n'
      "  <asset>\n" + "".join(f"    {a}\n" for a in x.assets) + "  </asset>\n"
      "  <worldbody>\n"
      '    <body name="wrist" pos="0 0 0">\n'
      '      <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>\n'
      + "".join(f"      {w}\n" for w in wrist) + inner + "\n    </body>\n"
      '    <body name="object" pos="0 0 0.3">\n      <freejoint name="object"/>\n'
      f'      <inertial pos="0 0 0" mass="{_f(m)}" diaginertia="{_f(*I)}"/>\n'
      '      <geom name="obj_box" type="box" size="0.02 0.02 0.02"/>\n'
      f'      <geom name="obj_sphere" type="sphere" size="0.02" pos="0 0 {_f(PARK)}"/>\n'
      f'      <geom name="obj_capsule" type="capsule" size="0.02 0.02" pos="0 0 {_f(2 * PARK)}"/>\n'
      "    </body>\n  </worldbody>\n"
      "  <contact>\n" + "".join(f"    {p}\n" for p in x.pairs) + "  </contact>\n"
      "  <equality>\n" + "".join(f"    {e}\n" for e in x.equalities) + "  </equality>\n"
      "  <actuator>\n" + "".join(f"    {a}\n" for a in act) + "  </actuator>\n</mujoco>\n")


def build_model(hand, desc, table, opt: SimOptions):
  """Compile the MJCF twice: once to measure the wrist joints' inertia, then with their gains."""
  import mujoco

  xml = _mjcf(hand, desc, table, opt)
  names = ("x", "y", "z", "rx", "ry", "rz")
  probe = mujoco.MjModel.from_xml_string(_fill(xml, {n: (1.0, 1.0) for n in names}))
  d = mujoco.MjData(probe)
  mujoco.mj_forward(probe, d)
  M = np.zeros((probe.nv, probe.nv))
  try:  # mujoco >= 3.3 takes (m, d, dst); older ones (m, dst, qM)
    mujoco.mj_fullM(probe, d, M)
  except TypeError:
    mujoco.mj_fullM(probe, M, d.qM)
  gains = {}
  for n in names:
    dof = probe.jnt_dofadr[probe.joint(f"wrist_{n}").id]
    inertia = M[dof, dof]
    gains[n] = (inertia * WRIST_OMEGA ** 2, 2 * inertia * WRIST_OMEGA)
  return mujoco.MjModel.from_xml_string(_fill(xml, gains))


def _fill(xml: str, gains: dict) -> str:
  for n, (kp, kv) in gains.items():
    xml = xml.replace(f"{{KP{n}}}", _f(kp)).replace(f"{{KV{n}}}", _f(kv))
  return xml


def _env_base():
  import trojax.sim.mjx_import  # noqa: F401  (mjx first, quietly: brax imports it)
  from brax.envs.base import Env

  return Env


class GraspEnv(_env_base()):
  """brax Env: one hand, an object subset (ids of GRASP_KINDS) and a grasp type."""

  def __init__(self, hand, object_ids, cfg: EnvConfig = EnvConfig(), *, description=None):
    from trojax.sim.mjx_import import mjx

    from trojax.sim.check import _description, float32
    from trojax.sim.grasps import sim_link_points

    if cfg.grasp_type not in ("power", "precision"):
      raise TrojaxError(f"grasp_type: expected 'power' or 'precision', got {cfg.grasp_type!r}")
    ids = tuple(object_ids)
    if not ids:
      raise TrojaxError("object_ids: the subset is empty")
    if len(ids) > 128:
      raise TrojaxError(f"object_ids: a subset holds at most 128 objects (supplementary B.1), got {len(ids)}")
    self.hand, self.cfg, self.object_ids = hand, cfg, ids
    desc = _description(hand, description)
    self.table = _object_table(ids, hand, cfg)
    self.model = build_model(hand, desc, self.table, cfg.sim)
    m = self.model
    J = hand.num_joints
    jid = [m.joint(n).id for n in hand.joint_names]
    self._q_adr = np.array([m.jnt_qposadr[j] for j in jid], np.int32)
    self._v_adr = np.array([m.jnt_dofadr[j] for j in jid], np.int32)
    wn = ("x", "y", "z", "rx", "ry", "rz")
    self._w_adr = np.array([m.jnt_qposadr[m.joint(f"wrist_{n}").id] for n in wn], np.int32)
    self._obj_body = m.body("object").id
    jo = m.joint("object").id
    self._obj_q, self._obj_v = int(m.jnt_qposadr[jo]), int(m.jnt_dofadr[jo])
    self._obj_geoms = np.array([m.geom(f"obj_{k}").id for k in objects_lib.GRASP_KINDS], np.int32)
    self._root = m.body("root").id
    # Contact links: every link with collision geometry; the root link is the palm.
    links, pts = sim_link_points(hand, desc, LINK_POINTS)
    body = {i: m.body("root" if i == 0 else f"link{i}").id for i in links}
    self._link_body = np.array([body[i] for i in links], np.int32)
    self._link_pts = np.asarray(pts, np.float32)
    self._palm_rows = np.flatnonzero(links == 0)
    self._finger_rows = np.flatnonzero(links != 0)
    if self._finger_rows.size == 0:
      raise TrojaxError(f"hand {hand.name!r}: no finger link has collision geometry")
    self._chain_of_row, self._num_chains = finger_chains(hand, links[self._finger_rows])
    signs = closing_signs(hand)
    lo, hi = np.asarray(hand.lower), np.asarray(hand.upper)
    open_limit = np.where(signs > 0, lo, hi)
    close_limit = np.where(signs > 0, hi, lo)
    self._q_open = hand.rest + OPEN_FRACTION * (open_limit - hand.rest) * (signs != 0)
    self._q_prior = hand.rest + rewards.PRIOR_CLOSE * (close_limit - hand.rest) * (signs != 0)
    self._lo, self._hi = lo, hi
    # Finger actions are closing fractions: -1 = the open start, +1 = the closing limit; joints
    # with no closing direction (twists, some abductions) span their limits.
    self._signs = signs
    self._a_from = np.where(signs != 0, self._q_open, lo)
    self._a_to = np.where(signs != 0, close_limit, hi)
    with float32():
      self.mx = mjx.put_model(m)
      self._d0 = mjx.make_data(self.mx)
      t = self.table
      self._tab = {k: jnp.asarray(t[k], jnp.float32)
                   for k in ("size", "mass", "inertia", "radius", "cloud", "T_object_root")}
      self._tab["kind"] = jnp.asarray(t["kind"], jnp.int32)
    self._J = J
    self._obs_size = 3 * J + 6 + 3 + 6 + 3 + len(self._finger_rows) + 1 + 3 + 3 + 3 + 1
    self._feature_size = 6 + J
    self.aim_prior = None  # (candidate aims (C,3), their closing priors (C,)) when calibrated
    aim = cfg.aim
    if isinstance(aim, str):
      if aim != "calibrate":
        raise TrojaxError(f"EnvConfig.aim: expected 3 numbers (m, palm frame) or 'calibrate', got {aim!r}")
      aim, self.aim_prior = calibrated_aim(self)
    self.aim = np.asarray(aim, np.float64).ravel()
    if self.aim.shape != (3,) or not np.isfinite(self.aim).all():
      raise TrojaxError(f"EnvConfig.aim: expected 3 finite numbers (m, palm frame), got {cfg.aim!r}")
    T = aimed(jnp.asarray(self.table["T_object_root"], jnp.float32), self.aim, hand.T_root_palm)
    self.table = dict(self.table, T_object_root=np.asarray(T))  # the cached table stays unaimed
    self._tab = dict(self._tab, T_object_root=T)

  # ------------------------------------------------------------------ brax API

  @property
  def observation_size(self) -> int:
    return self._obs_size

  @property
  def action_size(self) -> int:
    return 6 + self._J

  @property
  def backend(self) -> str:
    return "mjx"

  @property
  def num_objects(self) -> int:
    return len(self.object_ids)

  @property
  def episode_length(self) -> int:
    return GRASP_STEPS + LIFT_STEPS

  def _tables(self):
    """The object table as float32 device arrays (made once, in __init__)."""
    return self._tab

  def _model(self, o):
    """The subset's model with object o's geom sizes, positions, mass and inertia."""
    t = self._tables()
    kind = t["kind"][o]
    g = jnp.asarray(self._obj_geoms)
    m = self.mx
    size = m.geom_size.at[g[kind]].set(t["size"][o])
    park = jnp.stack([jnp.zeros(3), jnp.array([0.0, 0.0, PARK]), jnp.array([0.0, 0.0, 2 * PARK])])
    pos = m.geom_pos.at[g].set(jnp.where((jnp.arange(3) == kind)[:, None], 0.0, park))
    s = t["size"][o]
    rbound = jnp.stack([jnp.linalg.norm(s), s[0], s[0] + s[1]])[kind]
    return m.replace(geom_size=size, geom_pos=pos, geom_rbound=m.geom_rbound.at[g[kind]].set(rbound),
                     body_mass=m.body_mass.at[self._obj_body].set(t["mass"][o]),
                     body_inertia=m.body_inertia.at[self._obj_body].set(t["inertia"][o]))

  def reset(self, rng):
    return self._reset(rng, self._tables()["T_object_root"])

  def _reset(self, rng, T_object_root):
    """reset with the approach poses T_object_root (O,A,4,4) (the calibration tries several)."""
    from brax.envs.base import State
    from trojax.sim.mjx_import import mjx

    t = self._tables()
    k_obj, k_app, k_push, k_next = jax.random.split(rng, 4)
    o = jax.random.randint(k_obj, (), 0, self.num_objects)
    a = jax.random.randint(k_app, (), 0, T_object_root.shape[1])
    T_root_obj = se3.inverse(T_object_root[o, a])
    qpos = self._d0.qpos.at[jnp.asarray(self._q_adr)].set(jnp.asarray(self._q_open, jnp.float32))
    qpos = qpos.at[self._obj_q:self._obj_q + 3].set(T_root_obj[:3, 3])
    qpos = qpos.at[self._obj_q + 3:self._obj_q + 7].set(se3.matrix_to_quat(T_root_obj[:3, :3]))
    m = self._model(o)
    d = mjx.kinematics(m, self._d0.replace(qpos=qpos))
    up = T_root_obj[:3, 2]
    push = _perpendicular(jax.random.normal(k_push, (3,)), up)
    target = jnp.concatenate([jnp.asarray(self._q_open, jnp.float32), jnp.zeros(6)])
    quant = self._quantities(d, o)
    info = dict(t=jnp.zeros((), jnp.int32), object=o, target=target, dbar=quant["dbar"], up=up, push=push,
                ref=jnp.zeros(3), rise_ref=jnp.zeros(3), lift_base=jnp.zeros(3),
                feature=jnp.zeros(self._feature_size), T_object_root=jnp.eye(4),
                q_grasp=jnp.asarray(self._q_open, jnp.float32), touch=jnp.zeros(()), rng=k_next)
    obs = self._obs(d, o, info, quant)
    zero = jnp.zeros(())
    metrics = self._metrics(o, zero, zero, zero, zero)
    return State(pipeline_state=d, obs=obs, reward=zero, done=zero, metrics=metrics, info=info)

  def step(self, state, action):
    info, d = state.info, state.pipeline_state
    o, t = info["object"], info["t"]
    J = self._J
    m = self._model(o)
    tab = self._tables()
    a = jnp.clip(action, -1.0, 1.0)
    lo, hi = jnp.asarray(self._lo, jnp.float32), jnp.asarray(self._hi, jnp.float32)
    grasping = t < GRASP_STEPS
    a_from, a_to = jnp.asarray(self._a_from, jnp.float32), jnp.asarray(self._a_to, jnp.float32)
    schedule = jnp.minimum(1.0, (t + 1).astype(jnp.float32) / (GRASP_STEPS - 2))
    base = jnp.where(jnp.asarray(self._signs != 0), schedule, 0.5)
    frac = jnp.clip(base + RESIDUAL * a[6:], 0.0, 1.0)
    fingers = jnp.where(grasping, a_from + frac * (a_to - a_from), info["target"][:J])
    wr = jnp.asarray(WRIST_RANGE, jnp.float32)
    wrist = jnp.clip(info["target"][J:] + jnp.asarray(WRIST_SCALE, jnp.float32) * a[:6], -wr, wr)
    k_lift = (t - GRASP_STEPS + 1).astype(jnp.float32)
    lifted = info["lift_base"] + info["up"] * LIFT_HEIGHT * k_lift / LIFT_STEPS
    wrist = jnp.where(grasping, wrist, jnp.concatenate([lifted, info["target"][J + 3:]]))
    target = jnp.concatenate([fingers, wrist])
    weight = GRAVITY * tab["mass"][o]
    pushing = t >= GRASP_STEPS + LIFT_STEPS - PUSH_STEPS
    force = jnp.where(grasping, 0.0, 1.0) * weight * (-info["up"] + jnp.where(pushing, PUSH, 0.0) * info["push"])
    damp = jnp.where(grasping, float(np.exp(-HOLD_DAMPING * self.cfg.sim.timestep)), 1.0)
    d = _substeps(m, d, target, force, damp, self._obj_body, self._obj_v)
    quant = self._quantities(d, o)
    info = dict(info, t=t + 1, target=target)
    # End of grasping: the references the lifting phase is judged against; at SAVE_STEP, the grasp.
    end_grasp = t == GRASP_STEPS - 1
    save_now = t == SAVE_STEP
    T_world_obj, T_world_root = quant["T_world_obj"], quant["T_world_root"]
    T_object_root = se3.inverse(T_world_obj) @ T_world_root
    q_now = jnp.clip(d.qpos[jnp.asarray(self._q_adr)], lo, hi)
    feat = rewards.grasp_feature(T_object_root @ jnp.asarray(self.hand.T_root_palm, jnp.float32),
                                 self._q_norm(q_now), tab["radius"][o])
    sel = lambda new, old: jnp.where(end_grasp, new, old)
    saved = lambda new, old: jnp.where(save_now, new, old)
    info.update(ref=sel(quant["obj_in_root"], info["ref"]), rise_ref=sel(T_world_obj[:3, 3], info["rise_ref"]),
                lift_base=sel(wrist[:3], info["lift_base"]), T_object_root=saved(T_object_root, info["T_object_root"]),
                q_grasp=saved(q_now, info["q_grasp"]), feature=saved(feat, info["feature"]),
                touch=saved(self._touch(quant), info["touch"]))
    done = info["t"] >= GRASP_STEPS + LIFT_STEPS
    slip = jnp.linalg.norm(quant["obj_in_root"] - info["ref"])
    rise = jnp.dot(T_world_obj[:3, 3] - info["rise_ref"], info["up"])
    finite = jnp.all(jnp.isfinite(d.qpos))
    success = done & finite & (slip <= MAX_SLIP) & (rise >= 0.5 * LIFT_HEIGHT)
    r = rewards.grasp_reward(self.cfg.rewards, self.cfg.grasp_type == "precision", self._q_norm(q_now),
                             self._q_norm(jnp.asarray(self._q_prior, jnp.float32)), info["dbar"], quant["dbar"],
                             quant["dbar_palm"], done, success)
    r = r + self.cfg.rewards.w_touch * success.astype(r.dtype) * info["touch"]
    r = jnp.where(finite, r, 0.0)
    info["dbar"] = quant["dbar"]
    obs = self._obs(d, o, info, quant)
    obs = jnp.where(jnp.isfinite(obs), obs, 0.0)
    fdone = done.astype(jnp.float32)
    return state.replace(pipeline_state=d, obs=obs, reward=r, done=fdone, info=info,
                         metrics=self._metrics(o, success.astype(jnp.float32), fdone, slip, rise))

  def closing_prior(self, aims, key, num_envs: int):
    """(C,) success fraction of zero-action episodes (the closing schedule alone, the wrist
    still) with the unaimed approaches aimed at each palm point of aims (C,3): one compiled
    rollout, the same num_envs draws of object and approach for every candidate."""
    T0 = self._tables()["T_object_root"]
    zero = jnp.zeros(self.action_size)

    def episode(aim, k):
      s = self._reset(k, aimed(T0, aim, self.hand.T_root_palm))
      s, _ = jax.lax.scan(lambda s, _: (self.step(s, zero), None), s, None, length=self.episode_length)
      return s.metrics["success"]

    keys = jax.random.split(key, num_envs)
    per_aim = lambda aim: jnp.mean(jax.vmap(lambda k: episode(aim, k))(keys))
    return jax.jit(jax.vmap(per_aim))(jnp.asarray(aims, jnp.float32))

  # ------------------------------------------------------------------ pieces

  def _metrics(self, o, success, done, slip, rise):
    onehot = jax.nn.one_hot(o, self.num_objects, dtype=jnp.float32)
    return {"success": success, "success_by_object": onehot * success, "episodes_by_object": onehot,
            "slip": jnp.where(jnp.isfinite(slip), slip, 1.0), "rise": jnp.where(jnp.isfinite(rise), rise, -1.0)}

  def _q_norm(self, q):
    lo, hi = jnp.asarray(self._lo, q.dtype), jnp.asarray(self._hi, q.dtype)
    return 2.0 * (q - lo) / jnp.maximum(hi - lo, 1e-6) - 1.0

  def _touch(self, quant):
    return rewards.touch_fraction(self.cfg.rewards, quant["fingers"], jnp.asarray(self._chain_of_row),
                                  self._num_chains)

  def _quantities(self, d, o):
    tab = self._tables()
    T_world_root = se3.make(d.xmat[self._root], d.xpos[self._root])
    T_world_obj = se3.make(d.xmat[self._obj_body], d.xpos[self._obj_body])
    cloud = tab["cloud"][o] @ T_world_obj[:3, :3].T + T_world_obj[:3, 3]
    b = jnp.asarray(self._link_body)
    pts = jnp.einsum("lij,lpj->lpi", d.xmat[b], jnp.asarray(self._link_pts)) + d.xpos[b][:, None, :]
    dist = rewards.link_distances(pts, cloud)
    fingers = dist[jnp.asarray(self._finger_rows)]
    palm = dist[jnp.asarray(self._palm_rows)]
    dbar_palm = jnp.min(palm) if self._palm_rows.size else jnp.asarray(DBAR_MAX)
    obj_in_root = (se3.inverse(T_world_root) @ T_world_obj)[:3, 3]
    # Distances saturate at DBAR_MAX: an object knocked away must not weigh by how far it flew.
    fingers = jnp.minimum(fingers, DBAR_MAX)
    return dict(T_world_root=T_world_root, T_world_obj=T_world_obj, fingers=fingers, dbar=jnp.mean(fingers),
                dbar_palm=dbar_palm, obj_in_root=obj_in_root)

  def _obs(self, d, o, info, quant):
    tab = self._tables()
    J = self._J
    P = jnp.asarray(self.hand.T_root_palm, jnp.float32)
    T_palm_obj = se3.inverse(quant["T_world_root"] @ P) @ quant["T_world_obj"]
    R_world_palm = (quant["T_world_root"] @ P)[:3, :3]
    v_obj = R_world_palm.T @ d.qvel[self._obj_v:self._obj_v + 3]
    q = d.qpos[jnp.asarray(self._q_adr)]
    kind = jax.nn.one_hot(tab["kind"][o], 3, dtype=jnp.float32)
    phase = info["t"].astype(jnp.float32) / (GRASP_STEPS + LIFT_STEPS)
    parts = [self._q_norm(q), 0.1 * d.qvel[jnp.asarray(self._v_adr)], self._q_norm(info["target"][:J]),
             d.qpos[jnp.asarray(self._w_adr)] / jnp.asarray(WRIST_RANGE, jnp.float32),
             T_palm_obj[:3, 3] / 0.1, se3.matrix_to_6d(T_palm_obj[:3, :3]), 0.1 * v_obj,
             jnp.minimum(quant["fingers"] / 0.05, 2.0), jnp.minimum(quant["dbar_palm"] / 0.05, 2.0)[None],
             R_world_palm.T @ info["up"], kind, tab["size"][o] / 0.05, phase[None]]
    return jnp.concatenate([jnp.ravel(p).astype(jnp.float32) for p in parts])


# --------------------------------------------------------------------------- the approach aim


def finger_chains(hand, links) -> tuple[np.ndarray, int]:
  """(F,) finger link indices -> (F,) finger index per link, number of fingers. A finger is the
  subtree below one of the first moving joints under the root; links fixed to the palm, or
  below it by fixed joints only, form one more group of their own. (`HandModel.chain_base`, the
  root's child, which trojax.hand.features ranks fingers by, would join Schunk SVH's fixed palm
  part virtual_k to the middle finger hanging from it.)"""
  from trojax.hand.model import FIXED

  def top_moving(i):
    top = -1
    while i > 0:
      if hand.kind[i] != FIXED:
        top = i
      i = hand.parent[i]
    return top

  tops, chain = np.unique([top_moving(int(i)) for i in links], return_inverse=True)
  return chain.astype(np.int32), len(tops)


def aimed(T_object_root, aim, T_root_palm):
  """T_object_root (...,4,4) slid in its palm plane so that the palm point `aim` (3,) faces the
  object's centre where the palm origin did (the distance along the palm normal unchanged)."""
  R = T_object_root[..., :3, :3] @ jnp.asarray(T_root_palm[:3, :3], T_object_root.dtype)
  shift = R @ jnp.asarray(aim, T_object_root.dtype)
  return T_object_root.at[..., :3, 3].add(-shift)


def open_centroid(hand, q) -> np.ndarray:
  """(3,) the finger links' surface points' centroid at q (J,), in the palm frame, on its plane."""
  from trojax.hand.model import forward_kinematics

  f = hand.features
  rows = [g for g in range(len(f.link_index)) if f.mask[g] and f.link_index[g] != 0]
  if not rows:
    return np.zeros(3)
  T = np.asarray(forward_kinematics(hand, np.linalg.inv(hand.T_root_palm), np.asarray(q, np.float32)), np.float64)
  links = np.asarray(f.link_index)[rows]
  pts = np.einsum("gij,gpj->gpi", T[links, :3, :3], np.asarray(f.points)[rows]) + T[links, None, :3, 3]
  c = pts.reshape(-1, 3).mean(0)
  c[2] = 0.0
  return c


_AIMS: dict = {}


def calibrated_aim(env: GraspEnv) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
  """(aim (3,), (candidates (C,3), their closing priors (C,))): the candidate (AIM_FRACTIONS x the
  open fingers' centroid) whose closing prior holds most, one per hand, subset and approach
  settings (both grasp types share it). Costs one compiled zero-action rollout of C x
  calibrate_envs episodes."""
  from trojax.sim.check import float32

  c = env.cfg
  key = (id(env.hand), env.object_ids, c.approaches, c.standoff, c.seed, c.calibrate_envs, c.sim)
  if key not in _AIMS:
    aims = np.outer(AIM_FRACTIONS, open_centroid(env.hand, env._q_open))
    with float32():
      prior = np.asarray(env.closing_prior(aims, jax.random.PRNGKey(c.seed), c.calibrate_envs))
    _AIMS[key] = (env.hand, aims, prior)
  _, aims, prior = _AIMS[key]
  return aims[int(np.argmax(prior))], (aims, prior)


# --------------------------------------------------------------------------- helpers


def _substeps(m, d, target, force, damp, obj_body: int, obj_v: int):
  """SUBSTEPS physics steps: the object's velocity scaled by `damp` after each (the grasping
  phase's soft fixture) and its angular speed capped as in trojax.sim.check."""
  from trojax.sim.mjx_import import mjx

  lin = jnp.arange(obj_v, obj_v + 3)
  ang = jnp.arange(obj_v + 3, obj_v + 6)

  def body(d, _):
    d = d.replace(ctrl=target.astype(d.ctrl.dtype), xfrc_applied=d.xfrc_applied.at[obj_body, :3].set(force))
    d = mjx.step(m, d)
    w = d.qvel[ang] * damp
    speed = jnp.sqrt(jnp.sum(w * w))
    scale = jnp.where(speed > 64.0, 64.0 / jnp.where(speed > 0, speed, 1.0), 1.0)
    return d.replace(qvel=d.qvel.at[ang].set(w * scale).at[lin].multiply(damp)), None

  d, _ = jax.lax.scan(body, d, None, length=SUBSTEPS)
  return d


def _perpendicular(v, up):
  v = v - jnp.dot(v, up) * up
  return v / jnp.maximum(jnp.linalg.norm(v), 1e-6)

