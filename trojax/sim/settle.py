"""Dropping rigid bodies onto static geometry in MJX until they rest: `settler(...)(T_init)`.

Stage 2 drops one object on a table from 128 poses; stage 3 drops 15-25 obstacles around a static
target. Both are one MuJoCo model per (free bodies, static bodies, environment), `jax.vmap`ped over
a batch of initial pose sets, each a `lax.scan` over `mjx.step`, in float32 (trojax.sim.check's
`float32()`). `reference_settle` runs the same model in C MuJoCo (float64) for tests.

Decisions (numbers in `SettleOptions`):
* Until at rest. The scan runs in chunks of `chunk` = 0.25 s (one compiled call each); after at
  least `min_time` = 0.5 s the host stops as soon as every body of every batch element rested
  over the whole last chunk, else at `max_time` = 3 s. A body is at rest when, over the last
  chunk, its linear speed (body frame origin) stayed below `max_speed` = 1 cm/s and its angular
  speed below `max_spin` = 0.2 rad/s: the whole chunk, so a body at the top of a bounce (speed
  momentarily 0) does not count. Bodies that are not at rest are reported (`at_rest`), not fixed.
* Velocity damping `damping` = 1 1/s on every free dof (linear: rate x mass; angular: rate x mean
  principal inertia), so rolling spheres and cylinders stop on a frictional plane without
  rolling friction; at 1 1/s a 10 cm fall loses ~5% of its impact speed.
* Contacts: every geom collides (contype = conaffinity = 1) except static with static (MuJoCo
  skips world-welded pairs): bodies with the environment, with the static bodies and with each
  other. Pyramidal friction cones (cheaper than elliptic; settling does not need the check's
  grip), friction 1.0, condim 3, solref (2 timesteps, 1), solimp as trojax.sim.build; timestep
  5 ms, implicitfast, Newton with 10 iterations.
* Body geometry (`geometry`): "exact" uses the SceneObject's collision shapes (primitives, hulls
  <= 64 vertices) and its mass properties: what stage 2 needs, since resting poses are a
  property of the real shape; MJX then traces one collision function per distinct mesh, so
  every object is its own compile. "box" (stage 3's obstacles and static target) collides each
  object as the oriented bounding box of its collision shapes, with the box's own inertia at the
  object's mass, centred on the box. Why: box-box is one MJX collision function with 4 contacts
  per pair, independent of the mesh, so every model of the same kinds of parts (environment kind,
  number of statics and bodies) has the same static structure and jax reuses one compiled
  program across targets, obstacle sets and environment sizes (sizes, masses and poses are data
  in mjx.Model); 300 box-box pairs of 25 obstacles are affordable where 300 hull-hull pairs
  (convex_convex per distinct mesh pair) are not. The box encloses the object, so objects that
  rest on boxes never interpenetrate in reality, but may hover: a body resting on its box's face
  touches the support at the object's extreme point along that face (no gap to the support),
  while on another object's box it can hover by the slack between that object and its box.
  "fit" uses trojax.sim.build.fit_primitive per mesh shape (tighter, but per-object structure).
* Contacts kept (`contacts_per_body`, MJX only): MJX's collision emits a fixed number of
  contacts per geom pair (4 for box-box) whether or not the pair touches, and all of them become
  constraint rows. With N > 0 the step keeps the deepest N x K (max_contact_points), so rows scale
  with the bodies, not their pairs. C MuJoCo (reference_settle) ignores it: it emits only touching
  contacts. Default 0 (all); stage 3 sets 8.
* Parking: `park_pose(k)` puts body k far away (x = 50 + k m), resting on the infinite floor
  plane; callers park absent or discarded bodies so that one compiled model serves any subset.
"""

from __future__ import annotations

import collections
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from trojax.errors import TrojaxError
from trojax.hand.description import Geometry
from trojax.scene.objects import SceneObject
from trojax.scene.scene import EnvSpec
from trojax.sim.build import _f, _geom_xml, _Xml, fit_primitive
from trojax.sim.check import _mat_to_quat, float32

GEOMETRY_MODES = ("box", "fit", "exact")


@dataclasses.dataclass(frozen=True)
class SettleOptions:
  """Settling settings (defaults as documented in the module docstring)."""

  timestep: float = 0.005  # s
  chunk: float = 0.25  # s simulated per compiled call
  min_time: float = 0.5  # s
  max_time: float = 3.0  # s
  max_speed: float = 0.01  # m/s, rest test (whole last chunk)
  max_spin: float = 0.2  # rad/s
  damping: float = 1.0  # 1/s on every free dof
  friction: float = 1.0
  iterations: int = 10
  ls_iterations: int = 10
  solref: tuple[float, float] = (0.01, 1.0)
  solimp: tuple[float, ...] = (0.95, 0.99, 0.001, 0.5, 2.0)
  geometry: str = "exact"
  # MJX only: keep the deepest `contacts_per_body` x K contacts of each step (MJX's
  # `max_contact_points`; 0 keeps all). See the module docstring.
  contacts_per_body: int = 0


@dataclasses.dataclass(frozen=True)
class SettleResult:
  """(B,K,...) per batch element and body. T_world: the object frames (not the box frames)."""

  T_world: np.ndarray  # (B,K,4,4) float64
  at_rest: np.ndarray  # (B,K) bool
  speed: np.ndarray  # (B,K) m/s, largest linear speed over the last chunk
  spin: np.ndarray  # (B,K) rad/s, largest angular speed over the last chunk
  time: float  # s simulated


def _obb(obj: SceneObject) -> tuple[np.ndarray, np.ndarray]:
  """(T_object_box (4,4), extents (3,)) of the oriented bounding box of the collision shapes."""
  import trimesh

  from trojax.hand.features import geometry_mesh

  pts = np.concatenate([np.asarray(geometry_mesh(g).vertices, np.float64) for g in obj.shapes])
  to_origin, extents = trimesh.bounds.oriented_bounds(pts)
  return np.linalg.inv(to_origin), np.maximum(np.asarray(extents, np.float64), 1e-3)


def body_shapes(obj: SceneObject, mode: str) -> tuple[np.ndarray, tuple[Geometry, ...]]:
  """(T_object_body, shapes in the body frame) that the settler collides for `obj`."""
  if mode not in GEOMETRY_MODES:
    raise TrojaxError(f"geometry: expected one of {GEOMETRY_MODES}, got {mode!r}")
  if mode == "box":
    T, ext = _obb(obj)
    return T, (Geometry("box", np.eye(4), ext),)
  shapes = obj.shapes if mode == "exact" else tuple(fit_primitive(g) if g.kind == "mesh" else g for g in obj.shapes)
  return np.eye(4), tuple(shapes)


def _inertial(obj: SceneObject, mode: str, shapes) -> str:
  if mode == "box":  # a uniform box of the object's mass, centred on the box (see docstring)
    e = shapes[0].size
    I = obj.mass / 12.0 * np.array([e[1]**2 + e[2]**2, e[0]**2 + e[2]**2, e[0]**2 + e[1]**2])
    return f'<inertial pos="0 0 0" mass="{_f(obj.mass)}" diaginertia="{_f(*I)}"/>'
  I = 0.5 * (obj.inertia + obj.inertia.T)
  return (f'<inertial pos="{_f(*obj.com)}" mass="{_f(obj.mass)}" '
          f'fullinertia="{_f(I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])}"/>')


@dataclasses.dataclass(frozen=True, eq=False)
class Settler:
  """A compiled settle model: free `bodies` (K,), `statics` (S,) placed per call, `env`."""

  bodies: tuple[SceneObject, ...]
  statics: tuple[SceneObject, ...]
  env: EnvSpec
  options: SettleOptions
  xml: str
  model: object  # mujoco.MjModel
  T_object_body: np.ndarray  # (K,4,4) each body's frame in its object's frame
  T_object_static: np.ndarray  # (S,4,4)
  extents: np.ndarray  # (K,3) box extents ("box" mode), else the bounding box of the shapes
  static_ids: tuple[int, ...]  # MuJoCo body ids of the statics

  @property
  def num_bodies(self) -> int:
    return len(self.bodies)

  def park_pose(self, k: int) -> np.ndarray:
    """An object pose for body k far from everything, its body box resting on z = 0."""
    T_world_body = np.eye(4)
    T_world_body[:3, 3] = (50.0 + k, 50.0, self.extents[k, 2] / 2)
    return T_world_body @ np.linalg.inv(self.T_object_body[k])

  def __call__(self, T_init, T_static=None) -> SettleResult:
    """T_init (B,K,4,4) object poses -> SettleResult; T_static (B,S,4,4) the statics' poses."""
    T0, Ts = self._inputs(T_init, T_static)
    qpos = _qpos(T0 @ self.T_object_body)
    Tsb = Ts @ self.T_object_static if len(self.statics) else Ts
    spos, squat = Tsb[..., :3, 3], _quats(Tsb[..., :3, :3])
    o = self.options
    n = max(1, int(round(o.chunk / o.timestep)))
    layout = (n, self.static_ids, self.num_bodies)
    with float32():
      mx = _device_model(self)
      d = _init(mx, jnp.asarray(qpos, jnp.float32))
      sp, sq = jnp.asarray(spos, jnp.float32), jnp.asarray(squat, jnp.float32)
      t = 0.0
      while True:
        d, vmax, wmax = _chunk(layout, mx, d, sp, sq)
        t += n * o.timestep
        speed, spin = np.asarray(vmax, np.float64), np.asarray(wmax, np.float64)
        rest = (speed < o.max_speed) & (spin < o.max_spin)
        if (t >= o.min_time - 1e-9 and rest.all()) or t >= o.max_time - 1e-9:
          break
      q = np.asarray(d.qpos, np.float64)
    T = _poses(q, self.num_bodies) @ np.linalg.inv(self.T_object_body)
    finite = np.isfinite(T).all(axis=(-2, -1))
    return SettleResult(T, rest & finite, speed, spin, t)

  def compile(self, batch: int) -> None:
    """Compile, without running, the programs a call with `batch` elements runs (jax then
    reuses them), so that work can go on while another thread or process keeps the CPU busy."""
    o, K, S = self.options, self.num_bodies, len(self.statics)
    layout = (max(1, int(round(o.chunk / o.timestep))), self.static_ids, K)
    with float32():
      mx = _device_model(self)
      # Concrete (zero) inputs, not ShapeDtypeStructs: the data pytree that _init returns must be
      # the very structure a call passes, or jax compiles a second program for the call.
      d = _init(mx, jnp.zeros((batch, 7 * K), jnp.float32))
      z = lambda n: jnp.zeros((batch, S, n), jnp.float32)
      _chunk.lower(layout, mx, d, z(3), z(4)).compile()

  def _inputs(self, T_init, T_static):
    T0 = np.asarray(T_init, np.float64)
    K, S = self.num_bodies, len(self.statics)
    if T0.ndim != 4 or T0.shape[1:] != (K, 4, 4) or T0.shape[0] == 0:
      raise TrojaxError(f"T_init: expected shape (B, {K}, 4, 4) with B >= 1, got {T0.shape}")
    B = T0.shape[0]
    if S == 0:
      return T0, np.zeros((B, 0, 4, 4))
    if T_static is None:
      raise TrojaxError(f"T_static: the settler has {S} static bodies; pass their poses (B, {S}, 4, 4)")
    Ts = np.asarray(T_static, np.float64)
    if Ts.shape != (B, S, 4, 4):
      raise TrojaxError(f"T_static: expected shape ({B}, {S}, 4, 4), got {Ts.shape}")
    for name, a in (("T_init", T0), ("T_static", Ts)):
      if not np.isfinite(a).all():
        raise TrojaxError(f"{name}: contains NaN or infinite values")
    return T0, Ts


def _quats(R: np.ndarray) -> np.ndarray:
  flat = R.reshape(-1, 3, 3)
  return _mat_to_quat(flat).reshape(R.shape[:-2] + (4,)) if len(flat) else np.zeros(R.shape[:-2] + (4,))


def _qpos(T_world_body: np.ndarray) -> np.ndarray:
  """(B,K,4,4) -> (B,7K) free-joint qpos (pos, quat wxyz) per body."""
  pos, quat = T_world_body[..., :3, 3], _quats(T_world_body[..., :3, :3])
  return np.concatenate([pos, quat], axis=-1).reshape(T_world_body.shape[0], -1)


def _poses(qpos: np.ndarray, K: int) -> np.ndarray:
  """(B,7K) -> (B,K,4,4) body poses (quaternions renormalised)."""
  q = qpos.reshape(qpos.shape[0], K, 7)
  w, x, y, z = np.moveaxis(q[..., 3:] / np.linalg.norm(q[..., 3:], axis=-1, keepdims=True), -1, 0)
  R = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)
  T = np.zeros(q.shape[:2] + (4, 4))
  T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, q[..., :3], 1.0
  return T


# --------------------------------------------------------------------------- the model


def mjcf(bodies, statics, env: EnvSpec, opt: SettleOptions) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
  """(MJCF text, T_object_body (K,4,4), T_object_static (S,4,4), extents (K,3))."""
  x = _Xml()
  world = ["    " + _geom_xml(x, g, f"env_{name}", hull_max=10**6) for name, g in env.shapes()]
  T_static = []
  for i, o in enumerate(statics):
    T, shapes = body_shapes(o, opt.geometry)
    T_static.append(T)
    world.append(f'    <body name="static{i}" pos="0 0 0">')
    world += [f"      {_geom_xml(x, g, f's{i}_{k}', hull_max=10**6)}" for k, g in enumerate(shapes)]
    world.append("    </body>")
  T_body, extents = [], []
  for i, o in enumerate(bodies):
    T, shapes = body_shapes(o, opt.geometry)
    T_body.append(T)
    extents.append(shapes[0].size if opt.geometry == "box" else _box_extent(shapes))
    world += [f'    <body name="body{i}" pos="0 0 0">', f'      <freejoint name="body{i}"/>',
              f"      {_inertial(o, opt.geometry, shapes)}"]
    world += [f"      {_geom_xml(x, g, f'b{i}_{k}', hull_max=10**6)}" for k, g in enumerate(shapes)]
    world.append("    </body>")
  mu = opt.friction
  xml = (
      '<mujoco model="trojax_settle">\n'
      '  <compiler angle="radian" autolimits="true" boundmass="1e-5" boundinertia="1e-10"/>\n'
      f'  <option timestep="{_f(opt.timestep)}" integrator="implicitfast" cone="pyramidal" '
      f'solver="Newton" iterations="{opt.iterations}" ls_iterations="{opt.ls_iterations}"/>\n'
      f'  <default><geom contype="1" conaffinity="1" condim="3" friction="{_f(mu, 0.005, 1e-4)}" '
      f'solref="{_f(*opt.solref)}" solimp="{_f(*opt.solimp)}"/></default>\n'
      + _custom(opt, len(bodies))
      + "  <asset>\n" + "".join(f"    {a}\n" for a in x.assets) + "  </asset>\n"
      "  <worldbody>\n" + "".join(f"{w}\n" for w in world) + "  </worldbody>\n</mujoco>\n")
  eye = np.zeros((0, 4, 4))
  return (xml, np.stack(T_body) if T_body else eye, np.stack(T_static) if T_static else eye,
          np.asarray(extents, np.float64).reshape(-1, 3))


def _custom(opt: SettleOptions, bodies: int) -> str:
  """MJX's contact limit as an MJCF numeric (absent: no limit; C MuJoCo ignores it)."""
  if opt.contacts_per_body <= 0:
    return ""
  return f'  <custom><numeric name="max_contact_points" data="{int(opt.contacts_per_body) * bodies}"/></custom>\n'


def _box_extent(shapes) -> np.ndarray:
  from trojax.hand.features import geometry_mesh

  v = np.concatenate([np.asarray(geometry_mesh(g).vertices) for g in shapes])
  return v.max(0) - v.min(0)


def build_settler(bodies, env: EnvSpec | str = "table", statics=(), options: SettleOptions = SettleOptions()) -> Settler:
  """Compile the settle model in C MuJoCo (no caching; `settler` caches)."""
  import mujoco

  bodies, statics = tuple(bodies), tuple(statics)
  env = EnvSpec(env) if isinstance(env, str) else env
  for name, objs in (("bodies", bodies), ("statics", statics)):
    for i, o in enumerate(objs):
      if not isinstance(o, SceneObject):
        raise TrojaxError(f"{name}[{i}]: expected a SceneObject, got {type(o).__name__}")
  if not bodies:
    raise TrojaxError("bodies: nothing to settle (empty)")
  xml, T_body, T_static, extents = mjcf(bodies, statics, env, options)
  try:
    m = mujoco.MjModel.from_xml_string(xml)
  except Exception as e:
    raise TrojaxError(f"the generated settle MJCF did not compile in MuJoCo: {e}") from None
  for k in range(len(bodies)):  # velocity damping: rate x mass (linear), x mean inertia (angular)
    b = m.body(f"body{k}").id
    adr = int(m.jnt_dofadr[m.body_jntadr[b]])
    m.dof_damping[adr:adr + 3] = options.damping * float(m.body_mass[b])
    m.dof_damping[adr + 3:adr + 6] = options.damping * float(np.mean(m.body_inertia[b]))
  static_ids = tuple(int(m.body(f"static{i}").id) for i in range(len(statics)))
  return Settler(bodies, statics, env, options, xml, m, T_body, T_static, extents, static_ids)


_SETTLERS: collections.OrderedDict = collections.OrderedDict()
_MAX_SETTLERS = 16


def settler(bodies, env: EnvSpec | str = "table", statics=(), options: SettleOptions = SettleOptions()) -> Settler:
  """`build_settler`, cached by (bodies, statics, env, options); objects by identity (the cache
  holds them, so their ids stay theirs). The compiled jax program is shared further: jax reuses
  it for any model of the same static structure (see the module docstring)."""
  bodies, statics = tuple(bodies), tuple(statics)
  env = EnvSpec(env) if isinstance(env, str) else env
  key = (tuple(map(id, bodies)), tuple(map(id, statics)), env, options)
  if key not in _SETTLERS:
    _SETTLERS[key] = build_settler(bodies, env, statics, options)
    while len(_SETTLERS) > _MAX_SETTLERS:
      _SETTLERS.popitem(last=False)
  _SETTLERS.move_to_end(key)
  return _SETTLERS[key]


_DEVICE: dict = {}


def _device_model(s: Settler):
  """mjx.put_model(s.model), once per settler (call inside float32())."""
  from trojax.sim.mjx_import import mjx

  if id(s) not in _DEVICE or _DEVICE[id(s)][0] is not s:
    if len(_DEVICE) > _MAX_SETTLERS:
      _DEVICE.clear()
    mx = mjx.put_model(s.model)
    impl = getattr(mx, "_impl", None)
    if hasattr(impl, "geom_rbound_hfield"):  # a static copy of geom_rbound, read only for height
      # fields (none here): zeroed so that models differing only in sizes share one compile
      mx = mx.replace(_impl=impl.replace(geom_rbound_hfield=np.zeros_like(impl.geom_rbound_hfield)))
    _DEVICE[id(s)] = (s, mx)
  return _DEVICE[id(s)][1]


@jax.jit
def _init(mx, qpos):
  from trojax.sim.mjx_import import mjx

  d0 = mjx.make_data(mx)
  return jax.vmap(lambda q: d0.replace(qpos=q))(qpos)


@functools.partial(jax.jit, static_argnums=0)
def _chunk(layout, mx, d, static_pos, static_quat):
  """n steps of every batch element -> (data, max linear speed (B,K), max angular speed (B,K))."""
  from trojax.sim.mjx_import import mjx

  n, static_ids, K = layout
  ids = np.asarray(static_ids, np.int32)

  def one(d, sp, sq):
    m = mx
    if len(ids):
      m = mx.replace(body_pos=mx.body_pos.at[ids].set(sp), body_quat=mx.body_quat.at[ids].set(sq))

    def step(carry, _):
      d, vmax, wmax = carry
      d = mjx.step(m, d)
      qv = d.qvel.reshape(K, 6)
      v = jnp.sqrt(jnp.sum(qv[:, :3] ** 2, axis=1))
      w = jnp.sqrt(jnp.sum(qv[:, 3:] ** 2, axis=1))
      bad = ~jnp.isfinite(v) | ~jnp.isfinite(w)
      return (d, jnp.where(bad, jnp.inf, jnp.maximum(vmax, v)), jnp.where(bad, jnp.inf, jnp.maximum(wmax, w))), None

    zero = jnp.zeros(K, d.qpos.dtype)
    (d, vmax, wmax), _ = jax.lax.scan(step, (d, zero, zero), None, length=n)
    return d, vmax, wmax

  return jax.vmap(one)(d, static_pos, static_quat)


# --------------------------------------------------------------------------- C MuJoCo reference


def reference_settle(s: Settler, T_init, T_static=None) -> SettleResult:
  """The same settling for one element in C MuJoCo (float64): T_init (K,4,4), T_static (S,4,4)."""
  import copy

  import mujoco

  T0, Ts = s._inputs(np.asarray(T_init)[None], None if T_static is None else np.asarray(T_static)[None])
  m = copy.copy(s.model)
  if len(s.statics):
    Tsb = Ts[0] @ s.T_object_static
    m.body_pos[list(s.static_ids)] = Tsb[:, :3, 3]
    m.body_quat[list(s.static_ids)] = _quats(Tsb[:, :3, :3])
  d = mujoco.MjData(m)
  d.qpos[:] = _qpos(T0 @ s.T_object_body)[0]
  o, K = s.options, s.num_bodies
  n = max(1, int(round(o.chunk / o.timestep)))
  t = 0.0
  while True:
    vmax, wmax = np.zeros(K), np.zeros(K)
    for _ in range(n):
      mujoco.mj_step(m, d)
      qv = d.qvel.reshape(K, 6)
      vmax = np.maximum(vmax, np.linalg.norm(qv[:, :3], axis=1))
      wmax = np.maximum(wmax, np.linalg.norm(qv[:, 3:], axis=1))
    t += n * o.timestep
    rest = (vmax < o.max_speed) & (wmax < o.max_spin)
    if (t >= o.min_time - 1e-9 and rest.all()) or t >= o.max_time - 1e-9:
      break
  T = _poses(np.asarray(d.qpos)[None], K) @ np.linalg.inv(s.T_object_body)
  return SettleResult(T, rest[None] & np.isfinite(T).all(axis=(-2, -1)),
                      vmax[None], wmax[None], t)
