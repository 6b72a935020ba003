"""The MuJoCo/MJX model of a hand in a scene: MJCF text generated from HandModel + HandDescription + Scene.

One model per (hand, scene, protocol); every grasp of a batch runs on it, the wrist pose entering
as the root body's `body_pos`/`body_quat`, which trojax.sim.check sets per grasp inside the vmap.

Decisions (numbers in `SimOptions`):
* Time. timestep 5 ms: the Isaac check's dt 0.01 s with 2 substeps (REFERENCE.md §5).
  Integrator implicitfast (actuator and joint damping integrated implicitly); Newton solver,
  `iterations` = `ls_iterations` = 10 (50 changed no outcome in the C MuJoCo cases tried; MJX's loop runs to the
  slowest grasp of a batch).
* Implementation: MJX's JAX one by default; `impl="warp"` (MuJoCo Warp, the force protocol only)
  runs the same model with one shared Model and per-grasp Data (trojax.sim.check_warp).
* Friction cones: elliptic with impratio 10 (condim 3). With pyramidal cones MuJoCo's soft
  friction let palm-and-finger grasps creep out at ~4 mm/s under no load at all: 3 of 12
  hand-made Allegro wraps held, against 7 of 12 elliptic (and the procedural test grasp slid
  3.6 mm in hand while lifted, against 0.1 mm). Elliptic costs about 2.2x per step in MJX on the
  CPU (STACK.md: 2.4x); `cone="pyramidal", impratio=1` is the fast variant. DexGraspBench's
  MuJoCo check also uses elliptic cones.
* Contacts only where the check needs them, as explicit `<pair>`s (every geom has contype =
  conaffinity = 0, so nothing else collides and fingers never self-collide): hand geoms x object
  geoms (friction 3.0, the protocol's value); in scenes with an environment also hand geoms and
  the arm proxy x environment geoms, object x environment (friction 1.0, a table, not
  specified by the protocol). Contact stiffness solref = (2 timesteps, damping ratio 1), the
  stiffest MuJoCo recommends, solimp (0.95, 0.99, 1 mm).
* Speed knobs, all off by default (on the CPU, Allegro against a 64-vertex blob hull spends
  85% of a step in collision): `object_hull_vertices` re-cuts the object's hulls (32 vertices:
  2.6x faster collision, 16: 8x, but the cut surface moves by up to 3-9 mm / 11-17 mm on the
  pybullet blobs, against 0.6-2.2 mm at 64); `max_geom_pairs` lets MJX test only the k pairs
  of each collision function whose bounding spheres are nearest (k = 8: 2.6x; a grasp touching
  with more than k geoms of one kind loses contacts); `max_contact_points` keeps only the
  deepest contacts for the solver (no gain measured on the CPU).
* Hand collision geometry: boxes, spheres and capsules as they are; cylinders become capsules
  of the same radius and overall length (MJX has no cylinder-box or cylinder-mesh collision),
  discs (length < diameter) their bounding box. Meshes (`hand_geometry`): "fit" (default) makes
  each an enclosing capsule (along its oriented bounding box's longest side) or sphere, the
  smaller, unless the oriented bounding box itself is 1.3x tighter (`fit_primitive`: palms
  become boxes, phalanges capsules, Allegro's tips spheres); "hull" keeps its convex hull cut
  to `hand_hull_vertices` = 32 vertices. MJX traces one collision function per distinct mesh:
  Shadow's 21 link hulls made 21 (force) / 44 (clutter) function groups, fitted primitives make
  2 / 5, which is what keeps compile time and GPU throughput sane. The fit encloses the mesh
  (fingers get slightly fatter, never thinner). Hand density 1000 kg/m^3 over the collision
  volume (HandDescription carries no inertials; several library hands have none or broken
  ones, docs/HANDS.md); geometry-less moving links weigh 1 g.
* Joints: one MuJoCo joint per moving link with the HandModel's frames (origin, the joint about
  its anchor, post; tests check MuJoCo's body poses against trojax's FK). Mimic joints follow
  their source through `<equality><joint polycoef="offset multiplier">` (solref 2 timesteps);
  only actuated joints carry limits.
* Finger drives: a position actuator per actuated joint, kp = 5 N m/rad and kv = 0.2 s x kp,
  joint armature 1e-4 kg m^2. Isaac's kp 1000 / damping 200 rely on PhysX's implicit drives and
  its joint effort limits; what carries over is their ratio, a first-order lag of 0.2 s (the
  fingers reach 99% of the way in the 1 s closing phase, slowly enough not to flick a light
  object away). MuJoCo integrates kp explicitly; the implicit kv keeps it stable at 5 ms for any
  link inertia. kp = 5 grips with about 0.5-1 N m at the protocol's 15% overshoot (10-40 N at
  the fingertips), real servo-hand torques, against the 0.5 x mass N (~0.02-0.5 N) the force
  phase pulls with. Prismatic joints: the same per (5 cm)^2 (kp 2000 N/m).
  Mimic joints are damped too. MuJoCo solves the equality's force before it applies the
  implicit damping, so an undamped mimic joint takes the full pull of its damped source and
  runs ahead of it: on Schunk SVH the mimicked distal links reached 8-27 rad/s within 10 ms
  while their sources moved at 1.5, and knocked the free object away (2026-12-17: 9 of 114
  saved stage-1 grasps held the force check; with the damping 74). The source's kv is split:
  source and mimics each get kv / (1 + sum of the mimics' squared multipliers), so the coupled
  coordinate keeps the total damping kv and its 0.2 s lag (the same kv on every mimic on top
  of the source's slowed SVH's closing: its zero-action closing prior fell from 53% to 12%;
  split, it is 34% against 44% undamped, and 68 of the 114 saved grasps are kept, not 1).
* Wrist. force protocol: the root is welded to the world (no joint): "hand base fixed", exact.
  clutter protocol: three world-axis slide joints under the root (orientation held rigidly, as
  a stiff arm would), position actuators kp = M omega^2, kv = 2 M omega with omega = 100 rad/s
  and M the hand's mass; every hand body has gravcomp = 1 (the arm carries the hand's weight).
  No mocap weld: slides need no equality rows, and STACK.md saw a mocap weld go NaN on a GPU.
* Arm proxy (scenes with an environment): a capsule of radius 3.5 cm and length 35 cm behind the
  palm along -palm normal (the approach axis), starting 5 mm behind the palm's back surface,
  massless, colliding with the environment only.
* Object: one free body, explicit mass and inertia from trojax.scene (density 500 kg/m^3), its
  collision shapes (primitives or hulls of <= 64 vertices). Its rotation is damped at 0.5 1/s
  and its angular speed capped at 64 rad/s each step (trojax.sim.check), Isaac Gym's defaults
  for actors (AssetOptions.angular_damping, max_angular_velocity): MuJoCo's integrators treat
  gyroscopic forces explicitly, and an object flicked away spinning at ~25 rad/s spun up until
  MJX returned NaN; the cap bounds that, the damping adds nothing measurable to a held object.
* Environment parts and obstacles are static world geoms (tables and floors are planes); the
  force protocol leaves them out (REFERENCE.md §5 checks hand and object alone). Obstacles are
  their hulls by default; `obstacle_geometry="box"` makes each shape its oriented bounding box,
  as stage 3 settles them (trojax.scene.clutter): MJX traces one collision function per distinct
  mesh, and a scene of 20 mesh obstacles took 6 minutes to compile on two cores.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from trojax.errors import TrojaxError
from trojax.hand.description import Geometry, HandDescription
from trojax.hand.model import FIXED, PRISMATIC, HandModel
from trojax.scene.objects import hull_vertices
from trojax.scene.scene import Scene

PROTOCOLS = ("force", "clutter")


# warp.JaxCallableGraphMode's names: who captures MuJoCo Warp's step as a CUDA graph, if anyone.
WARP_GRAPH_MODES = ("NONE", "JAX", "WARP", "WARP_STAGED", "WARP_STAGED_EX")


@dataclasses.dataclass(frozen=True)
class SimOptions:
  """Simulation settings (defaults as documented in the module docstring)."""

  timestep: float = 0.005  # s
  iterations: int = 10  # Newton iterations
  ls_iterations: int = 10  # line-search iterations
  cone: str = "elliptic"
  impratio: float = 10.0  # frictional-to-normal impedance ratio (elliptic cones): stiffer friction
  object_friction: float = 3.0  # hand-object pairs (REFERENCE.md §5)
  env_friction: float = 1.0  # pairs with the environment
  solref: tuple[float, float] = (0.01, 1.0)  # contacts: time constant (s), damping ratio
  solimp: tuple[float, ...] = (0.95, 0.99, 0.001, 0.5, 2.0)
  kp: float = 5.0  # finger position gain, N m/rad
  drive_time: float = 0.2  # s: finger damping kv = kp x drive_time (Isaac's 200 / 1000)
  mimic_damping: bool = True  # mimic joints share their source's kv as joint damping (module docstring)
  armature: float = 1e-4  # finger joint armature, kg m^2
  prismatic_scale: float = 0.05  # m: prismatic gains = revolute ones / scale^2
  hand_density: float = 1000.0  # kg/m^3
  wrist_omega: float = 100.0  # rad/s, wrist slide bandwidth (clutter)
  arm_radius: float = 0.035  # m
  arm_length: float = 0.35  # m
  hand_geometry: str = "fit"  # hand meshes: "fit" (smallest enclosing box/capsule/sphere) or "hull"
  hand_hull_vertices: int = 32  # for hand_geometry="hull"
  max_contact_points: int | None = None  # MJX: keep only the deepest contacts
  max_geom_pairs: int | None = None  # MJX: per collision function, only the nearest pairs
  object_hull_vertices: int | None = None  # re-cut the object's hulls (None: as the scene has them)
  obstacle_geometry: str = "exact"  # obstacles' shapes as they are, or "box": oriented bounding boxes
  object_angular_damping: float = 0.5  # 1/s (Isaac Gym's actor default)
  object_max_angular_velocity: float = 64.0  # rad/s (Isaac Gym's actor default), enforced per step
  impl: str = "jax"  # MJX implementation of the check's steps: "jax", or "warp" (force protocol; trojax.sim.check)
  warp_contacts: int | None = None  # impl="warp": contacts allocated a world (None: 4 per contact pair)
  warp_graph: str | None = None  # impl="warp": CUDA graph capture (warp.JaxCallableGraphMode name; None: MJX's)
  early_exit: bool = False  # impl="warp": drop grasps failed by the first pull (trojax.sim.check_warp)

  def __post_init__(self):
    for name, allowed in (("cone", ("elliptic", "pyramidal")), ("hand_geometry", ("fit", "hull")),
                          ("obstacle_geometry", ("exact", "box")), ("impl", ("jax", "warp"))):
      if getattr(self, name) not in allowed:
        raise TrojaxError(f"SimOptions.{name}: expected one of {allowed}, got {getattr(self, name)!r}")
    if self.warp_graph not in (None,) + WARP_GRAPH_MODES:
      raise TrojaxError(f"SimOptions.warp_graph: expected None or one of {WARP_GRAPH_MODES}, "
                        f"got {self.warp_graph!r}")
    if self.early_exit and self.impl != "warp":
      raise TrojaxError("SimOptions.early_exit: only impl='warp' runs the force check in two calls")
    if self.warp_contacts is not None and self.warp_contacts < 1:
      raise TrojaxError(f"SimOptions.warp_contacts: must be at least 1 (or None), got {self.warp_contacts}")


@dataclasses.dataclass(frozen=True, eq=False)
class Sim:
  """A compiled MuJoCo model and where the hand, object and environment live in it."""

  hand: HandModel
  scene: Scene
  protocol: str
  options: SimOptions
  xml: str
  model: object  # mujoco.MjModel
  root_body: int
  object_body: int
  object_qpos: int  # address of the object's free joint (pos 3, quat 4)
  object_dof: int  # its velocity address (linear 3, angular 3)
  hand_links: np.ndarray  # (K,) HandModel link indices that have a MuJoCo joint
  hand_qpos: np.ndarray  # (K,) their qpos addresses
  wrist_qpos: np.ndarray  # (3,) slide qpos addresses (clutter), else (0,)
  hand_geoms: np.ndarray  # geom ids
  arm_geoms: np.ndarray
  object_geoms: np.ndarray
  env_geoms: np.ndarray  # environment parts and obstacles
  hand_mass: float
  object_mass: float

  @property
  def num_actuators(self) -> int:
    return int(self.model.nu)


def _f(*v) -> str:
  return " ".join(f"{float(x):.9g}" for x in v)


def _quat(R) -> np.ndarray:
  q = np.zeros(4)
  mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
  return q


def _pose_attr(T) -> str:
  return f'pos="{_f(*T[:3, 3])}" quat="{_f(*_quat(T[:3, :3]))}"'


class _Xml:
  """Collects MJCF fragments: assets, geoms, pairs, equalities, actuators."""

  def __init__(self):
    self.assets, self.pairs, self.equalities, self.actuators = [], [], [], []

  def pair(self, a: str, b: str, mu: float, opt: "SimOptions") -> None:
    """An explicit contact pair (condim 3) with sliding friction mu and the options' solref/solimp."""
    self.pairs.append(f'<pair geom1="{a}" geom2="{b}" condim="3" friction="{_f(mu, mu, 0.005, 1e-4, 1e-4)}" '
                      f'solref="{_f(*opt.solref)}" solimp="{_f(*opt.solimp)}"/>')

  def mesh(self, name: str, vertices, faces) -> None:
    self.assets.append(f'<mesh name="{name}" vertex="{_f(*np.ravel(vertices))}" '
                       f'face="{" ".join(str(int(i)) for i in np.ravel(faces))}"/>')


def _geom_xml(x: _Xml, g: Geometry, name: str, T_extra=None, *, hull_max: int, density=None) -> str:
  """One MJCF geom for a Geometry (in its body's frame, after T_extra)."""
  T = g.T_link_geom if T_extra is None else T_extra @ g.T_link_geom
  dens = "" if density is None else f' density="{_f(density)}"'
  kind, s = g.kind, np.asarray(g.size, np.float64)
  if kind == "cylinder":
    r, l = s
    kind, s = ("capsule", np.array([r, l - 2 * r])) if l >= 2 * r else ("box", np.array([2 * r, 2 * r, l]))
  if kind == "box":
    return f'<geom name="{name}" type="box" size="{_f(*(s / 2))}" {_pose_attr(T)}{dens}/>'
  if kind == "sphere":
    return f'<geom name="{name}" type="sphere" size="{_f(s[0])}" {_pose_attr(T)}{dens}/>'
  if kind == "capsule":
    return f'<geom name="{name}" type="capsule" size="{_f(s[0], max(s[1], 1e-6) / 2)}" {_pose_attr(T)}{dens}/>'
  if kind == "plane":
    return f'<geom name="{name}" type="plane" size="2 2 0.01" {_pose_attr(T)}/>'
  if kind == "mesh":
    return _mesh_geom(x, g, name, T_extra, hull_max, dens)
  raise TrojaxError(f"geometry {name!r}: unknown kind {kind!r}")


def _mesh_geom(x: _Xml, g: Geometry, name: str, T_extra, hull_max: int, dens: str) -> str:
  from trojax.hand.features import geometry_mesh

  pts = np.asarray(geometry_mesh(g).vertices, np.float64)  # in the body frame (T_link_geom applied)
  if T_extra is not None:
    pts = pts @ T_extra[:3, :3].T + T_extra[:3, 3]
  try:
    v, f = hull_vertices(pts, hull_max)
    solid = len(v) >= 4 and abs(np.linalg.det(np.cov((v - v.mean(0)).T))) > 1e-24
  except Exception:  # qhull refuses flat point sets
    solid = False
  if not solid:  # a flat or degenerate mesh: its bounding box, at least 1 mm thick
    lo, hi = pts.min(0), pts.max(0)
    T = np.eye(4)
    T[:3, 3] = (lo + hi) / 2
    return f'<geom name="{name}" type="box" size="{_f(*np.maximum((hi - lo) / 2, 5e-4))}" {_pose_attr(T)}{dens}/>'
  x.mesh(f"mesh_{name}", v, f)
  return f'<geom name="{name}" type="mesh" mesh="mesh_{name}"{dens}/>'


def fit_primitive(g: Geometry, *, round_bias: float = 1.3) -> Geometry:
  """An enclosing primitive for a mesh, in the same (link) frame: the oriented bounding box, a
  capsule along the box's longest side, or a sphere (Badoiu-Clarkson). The smaller of capsule
  and sphere wins unless the box is more than `round_bias` times tighter: round shapes are
  cheaper in MJX and kinder to fingertip contacts than box corners."""
  import trimesh

  from trojax.hand.features import geometry_mesh

  pts = np.asarray(geometry_mesh(g).vertices, np.float64)
  to_origin, extents = trimesh.bounds.oriented_bounds(pts)
  T_link_obb = np.linalg.inv(to_origin)
  local = pts @ to_origin[:3, :3].T + to_origin[:3, 3]
  k = int(np.argmax(extents))
  t, d = local[:, k], np.linalg.norm(np.delete(local, k, axis=1), axis=1)
  r = float(d.max())
  h = max(float(np.max(np.abs(t) - np.sqrt(np.maximum(r * r - d * d, 0.0)))), 0.0)
  c, rs = _enclosing_sphere(pts)
  v_box = float(np.prod(extents))
  v_cap = np.pi * r * r * 2 * h + 4 / 3 * np.pi * r ** 3
  v_sph = 4 / 3 * np.pi * rs ** 3
  if min(v_cap, v_sph) > round_bias * v_box:
    return Geometry("box", T_link_obb, np.asarray(extents, np.float64))
  if v_sph <= v_cap:
    T = np.eye(4)
    T[:3, 3] = c
    return Geometry("sphere", T, np.array([rs]))
  to_z = np.eye(4)  # the capsule's axis is its local z: turn the box's side k onto it
  to_z[:3, :3] = np.roll(np.eye(3), 2 - k, axis=0).T
  return Geometry("capsule", T_link_obb @ to_z, np.array([r, 2 * h]))


def _enclosing_sphere(pts: np.ndarray, iterations: int = 200) -> tuple[np.ndarray, float]:
  """Badoiu-Clarkson: step the centre toward the farthest point by 1/(i+1); then enclose all."""
  c = pts.mean(0)
  for i in range(iterations):
    far = pts[int(np.argmax(np.linalg.norm(pts - c, axis=1)))]
    c = c + (far - c) / (i + 2)
  return c, float(np.linalg.norm(pts - c, axis=1).max())


# --------------------------------------------------------------------------- the hand


def _kept_links(hand: HandModel, desc: HandDescription) -> list[int]:
  """Links that become bodies: all but geometry-less fixed leaves (fingertip frames)."""
  keep = [True] * hand.num_links
  for i in reversed(range(1, hand.num_links)):
    has_child = any(keep[c] and hand.parent[c] == i for c in range(hand.num_links))
    if hand.kind[i] == FIXED and not desc.geometry.get(hand.link_names[i]) and not has_child:
      keep[i] = False
  return [i for i in range(hand.num_links) if keep[i]]


def _joint_names(hand: HandModel, desc: HandDescription) -> dict[int, str]:
  by_child = {j.child: j.name for j in desc.joints}
  return {i: by_child[hand.link_names[i]] for i in range(1, hand.num_links) if hand.kind[i] != FIXED}


def _hand_xml(x: _Xml, hand: HandModel, desc: HandDescription, opt: SimOptions, *,
              arm: str, gravcomp: bool) -> str:
  kept = _kept_links(hand, desc)
  jname = _joint_names(hand, desc)
  actuated = {n: k for k, n in enumerate(hand.joint_names)}
  children = {i: [c for c in kept if hand.parent[c] == i] for i in kept}
  gc = ' gravcomp="1"' if gravcomp else ""
  share = _damping_shares(hand, kept, jname, opt)

  def body(i: int, depth: int) -> str:
    pad = "  " * depth
    link = hand.link_names[i]
    lines = []
    if i == 0:
      lines.append(f'{pad}<body name="root" pos="0 0 0"{gc}>')
    else:
      T_body = hand.origin[i] @ hand.post[i]
      lines.append(f'{pad}<body name="link{i}" {_pose_attr(T_body)}{gc}>')
    if hand.kind[i] != FIXED:
      is_actuated = jname[i] in actuated
      damping = 0.0 if is_actuated or not opt.mimic_damping else \
          opt.kp * opt.drive_time / share[hand.joint_names[hand.source[i]]]
      lines.append(pad + "  " + _joint_xml(hand, i, jname[i], is_actuated, opt, damping=damping))
    geoms = desc.geometry.get(link, ())
    if opt.hand_geometry == "fit":
      geoms = tuple(fit_primitive(g) if g.kind == "mesh" else g for g in geoms)
    for k, g in enumerate(geoms):
      lines.append(pad + "  " + _geom_xml(x, g, f"h{i}_{k}", hull_max=opt.hand_hull_vertices,
                                          density=opt.hand_density))
    if not geoms:
      lines.append(f'{pad}  <inertial pos="0 0 0" mass="0.001" diaginertia="1e-8 1e-8 1e-8"/>')
    if i == 0 and arm:
      lines.append(pad + "  " + arm)
    for c in children[i]:
      lines.append(body(c, depth + 1))
    lines.append(f"{pad}</body>")
    return "\n".join(lines)

  for i in kept[1:]:
    if hand.kind[i] == FIXED:
      continue
    name = jname[i]
    src = hand.joint_names[hand.source[i]]
    if name != src or abs(hand.multiplier[i] - 1) > 1e-12 or abs(hand.offset[i]) > 1e-12:
      coef = f"{_f(hand.offset[i], hand.multiplier[i])} 0 0 0"
      x.equalities.append(f'<joint joint1="{name}" joint2="{src}" polycoef="{coef}" solref="{_f(*opt.solref)}"/>')
  for k, n in enumerate(hand.joint_names):
    i = next(i for i in kept if jname.get(i) == n)
    scale = 1.0 / opt.prismatic_scale ** 2 if hand.kind[i] == PRISMATIC else 1.0
    kp = opt.kp * scale
    x.actuators.append(f'<position name="act_{k}" joint="{n}" kp="{_f(kp)}" '
                       f'kv="{_f(kp * opt.drive_time / share[n])}"/>')
  return body(0, 2)


def _damping_shares(hand: HandModel, kept, jname, opt: SimOptions) -> dict[str, float]:
  """Per actuated joint, 1 + the sum of its mimic joints' squared multipliers (1 without mimic
  damping): its kv is divided by this and every mimic joint gets the same damping, so the
  coupled coordinate keeps the drive's total damping kv (its 0.2 s lag) and each joint of the
  chain is damped alike (module docstring)."""
  share = {n: 1.0 for n in hand.joint_names}
  if opt.mimic_damping:
    for i in kept[1:]:
      if hand.kind[i] != FIXED and jname[i] not in share:
        share[hand.joint_names[hand.source[i]]] += float(hand.multiplier[i]) ** 2
  return share


def _joint_xml(hand: HandModel, i: int, name: str, actuated: bool, opt: SimOptions,
               damping: float = 0.0) -> str:
  R_p, t_p = hand.post[i][:3, :3], hand.post[i][:3, 3]
  anchor, axis = -R_p.T @ t_p, R_p.T @ hand.axis[i]
  kind = "slide" if hand.kind[i] == PRISMATIC else "hinge"
  scale = 1.0 / opt.prismatic_scale ** 2 if kind == "slide" else 1.0
  attrs = ""
  if actuated:
    k = hand.joint_names.index(name)
    attrs = f' limited="true" range="{_f(hand.lower[k], hand.upper[k])}"'
  elif damping > 0:
    attrs = f' damping="{_f(damping * scale)}"'
  return (f'<joint name="{name}" type="{kind}" pos="{_f(*anchor)}" axis="{_f(*axis)}" '
          f'armature="{_f(opt.armature * scale)}"{attrs}/>')


def arm_capsule(hand: HandModel, desc: HandDescription, opt: SimOptions = SimOptions()):
  """The arm proxy in the root frame: (p0 (3,), p1 (3,), radius), behind the palm along -palm
  normal (p0 the end nearer the palm)."""
  from trojax.hand.features import link_mesh

  T = hand.T_root_palm
  back = 0.0
  m = link_mesh(desc, hand.link_names[0])
  if m is not None:
    z = (np.asarray(m.vertices) - T[:3, 3]) @ T[:3, 2]
    back = max(0.0, -float(z.min()))
  z_axis, o = T[:3, 2], T[:3, 3]
  r = opt.arm_radius
  p0 = o - (back + 0.005 + r) * z_axis
  p1 = p0 - opt.arm_length * z_axis
  return p0, p1, float(r)


def _arm_xml(hand: HandModel, desc: HandDescription, opt: SimOptions) -> str:
  """The arm proxy capsule geom (`arm_capsule`)."""
  p0, p1, r = arm_capsule(hand, desc, opt)
  return f'<geom name="arm" type="capsule" size="{_f(r)}" fromto="{_f(*p0, *p1)}" density="0"/>'


# --------------------------------------------------------------------------- the scene


def _object_xml(x: _Xml, scene: Scene, opt: SimOptions) -> str:
  o, T = scene.target, scene.T_world_object
  I = 0.5 * (o.inertia + o.inertia.T)
  inertial = (f'<inertial pos="{_f(*o.com)}" mass="{_f(o.mass)}" '
              f'fullinertia="{_f(I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])}"/>')
  hull_max = opt.object_hull_vertices or 10**6
  geoms = [_geom_xml(x, g, f"obj_{k}", hull_max=hull_max) for k, g in enumerate(o.shapes)]
  return "\n".join([f'    <body name="object" {_pose_attr(T)}>', '      <freejoint name="object"/>',
                    f"      {inertial}"] + [f"      {g}" for g in geoms] + ["    </body>"])


def _env_xml(x: _Xml, scene: Scene, opt: SimOptions) -> list[str]:
  out = [_geom_xml(x, g, f"env_{name}", hull_max=10**6) for name, g in scene.env.shapes()]
  for i, (ob, T) in enumerate(zip(scene.obstacles, scene.T_world_obstacles)):
    shapes = ob.shapes
    if opt.obstacle_geometry == "box":  # round_bias 0: the oriented bounding box, always
      shapes = [fit_primitive(g, round_bias=0.0) if g.kind == "mesh" else g for g in shapes]
    out += [_geom_xml(x, g, f"env_obs{i}_{k}", T, hull_max=10**6) for k, g in enumerate(shapes)]
  return ["    " + g for g in out]


def _pairs(x: _Xml, hand_geoms, object_geoms, env_geoms, arm: bool, opt: SimOptions) -> None:
  for h in hand_geoms:
    for o in object_geoms:
      x.pair(h, o, opt.object_friction, opt)
  for e in env_geoms:
    for h in hand_geoms + (["arm"] if arm else []) + object_geoms:
      x.pair(h, e, opt.env_friction, opt)


def mjcf(hand: HandModel, desc: HandDescription, scene: Scene, protocol: str,
         opt: SimOptions = SimOptions()) -> str:
  """MJCF text of the hand (root at the origin), the object and, for 'clutter', the environment.

  The force protocol leaves the environment out: REFERENCE.md §5 checks hand and object alone.
  """
  if protocol not in PROTOCOLS:
    raise TrojaxError(f"protocol: expected one of {PROTOCOLS}, got {protocol!r}")
  scene.require_geometry("building a simulation")
  x = _Xml()
  with_env = protocol == "clutter"
  arm = _arm_xml(hand, desc, opt) if with_env else ""
  hand_body = _hand_xml(x, hand, desc, opt, arm=arm, gravcomp=with_env)
  env = _env_xml(x, scene, opt) if with_env else []
  obj = _object_xml(x, scene, opt)
  hand_geoms = [f"h{i}_{k}" for i in _kept_links(hand, desc)
                for k in range(len(desc.geometry.get(hand.link_names[i], ())))]
  obj_geoms = [f"obj_{k}" for k in range(len(scene.target.shapes))]
  env_geoms = [l.split('name="')[1].split('"')[0] for l in env]
  _pairs(x, hand_geoms, obj_geoms, env_geoms, bool(arm), opt)
  if with_env:
    hand_body = _wrist(hand_body, opt)
  gravity = "0 0 -9.81" if with_env else "0 0 0"
  numerics = [(n, v) for n, v in (("max_contact_points", opt.max_contact_points),
                                   ("max_geom_pairs", opt.max_geom_pairs)) if v is not None]
  numeric = "" if not numerics else "  <custom>" + "".join(
      f'<numeric name="{n}" data="{int(v)}"/>' for n, v in numerics) + "</custom>\n"
  act = list(x.actuators)
  if with_env:
    act += [f'<position name="act_wrist_{a}" joint="wrist_{a}" kp="{{KPW}}" kv="{{KVW}}"/>' for a in "xyz"]
  return (
      '<mujoco model="trojax_sim">\n'
      '  <compiler angle="radian" autolimits="true" boundmass="1e-5" boundinertia="1e-10"/>\n'
      f'  <option timestep="{_f(opt.timestep)}" integrator="implicitfast" cone="{opt.cone}" '
      f'solver="Newton" iterations="{opt.iterations}" ls_iterations="{opt.ls_iterations}" '
      f'impratio="{_f(opt.impratio)}" gravity="{gravity}"/>\n'
      '  <default><geom contype="0" conaffinity="0" condim="3"/></default>\n'
      + numeric
      + "  <asset>\n" + "".join(f"    {a}\n" for a in x.assets) + "  </asset>\n"
      "  <worldbody>\n" + "".join(f"{e}\n" for e in env) + hand_body + "\n" + obj + "\n  </worldbody>\n"
      "  <contact>\n" + "".join(f"    {p}\n" for p in x.pairs) + "  </contact>\n"
      "  <equality>\n" + "".join(f"    {e}\n" for e in x.equalities) + "  </equality>\n"
      "  <actuator>\n" + "".join(f"    {a}\n" for a in act) + "  </actuator>\n"
      "</mujoco>\n")


def _wrist(hand_body: str, opt: SimOptions) -> str:
  """Wrap the hand root in a body carrying three world-axis slides (clutter's lifting wrist)."""
  inner = "\n".join("  " + l for l in hand_body.splitlines())
  return ('    <body name="wrist" pos="0 0 0" gravcomp="1">\n'
          '      <inertial pos="0 0 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>\n'
          + "".join(f'      <joint name="wrist_{a}" type="slide" axis="{ax}"/>\n'
                    for a, ax in zip("xyz", ("1 0 0", "0 1 0", "0 0 1")))
          + inner + "\n    </body>")


def build_sim(hand: HandModel, desc: HandDescription, scene: Scene, protocol: str,
          opt: SimOptions = SimOptions()) -> Sim:
  """Compile the model in C MuJoCo and record the indices the check needs."""
  if tuple(desc.links) != tuple(hand.link_names):
    raise TrojaxError(f"description: its links do not match hand {hand.name!r}'s; pass the "
                      f"HandDescription the HandModel was built from")
  xml = mjcf(hand, desc, scene, protocol, opt)
  if protocol == "clutter":
    # The wrist gains need the hand's mass, known once compiled: compile, then fill them in.
    probe = _compile(xml.replace("{KPW}", "1").replace("{KVW}", "1"))
    mass = float(probe.body_subtreemass[probe.body("wrist").id])
    w = opt.wrist_omega
    xml = xml.replace("{KPW}", _f(mass * w * w)).replace("{KVW}", _f(2 * mass * w))
  m = _compile(xml)
  sim = _indices(hand, desc, scene, protocol, opt, xml, m)
  # Damp only the object's rotation (its free joint's last three dofs), by the same rate about
  # every axis: damping = rate x mean principal inertia.
  m.dof_damping[sim.object_dof + 3:sim.object_dof + 6] = opt.object_angular_damping * float(
      np.mean(m.body_inertia[sim.object_body]))
  return sim


def _compile(xml: str):
  try:
    return mujoco.MjModel.from_xml_string(xml)
  except Exception as e:
    raise TrojaxError(f"the generated MJCF did not compile in MuJoCo: {e}") from None


def _indices(hand, desc, scene, protocol, opt, xml, m) -> Sim:
  def ids(prefix):
    return np.array([g for g in range(m.ngeom) if (m.geom(g).name or "").startswith(prefix)], np.int32)

  jname = _joint_names(hand, desc)
  links = np.array([i for i in _kept_links(hand, desc) if i in jname], np.int32)
  qadr = np.array([m.jnt_qposadr[m.joint(jname[i]).id] for i in links], np.int32)
  wrist = np.array([m.jnt_qposadr[m.joint(f"wrist_{a}").id] for a in "xyz"], np.int32) \
      if protocol == "clutter" else np.zeros(0, np.int32)
  root = m.body("root").id
  obj = m.body("object").id
  hand_mass = float(m.body_subtreemass[root])
  jnt = m.joint("object").id
  return Sim(hand, scene, protocol, opt, xml, m, root, obj, int(m.jnt_qposadr[jnt]), int(m.jnt_dofadr[jnt]),
             links, qadr, wrist, ids("h"), ids("arm"), ids("obj_"), ids("env_"), hand_mass,
             float(m.body_mass[obj]))
