"""Host-side hand description, read from URDF (through yourdfpy) or MJCF (through mujoco).

A description is plain numpy: one `JointDesc` per non-root link (the joint that moves the link
relative to its parent), in topological order, plus the collision geometry of every link. The
device-side `HandModel` (model.py) is built from it once.

Kinematics of one link, in the parent link's frame:
  T_parent_link = origin @ motion(axis, value) @ post
where `origin` is the URDF joint origin (for MJCF: body pose, then the joint anchor), `motion` a
rotation about `axis` (revolute, continuous) or a translation along it (prismatic), and `post` the
inverse anchor offset (identity for URDF). A mimic joint's value is `multiplier * q_src + offset`.
"""

from __future__ import annotations

import dataclasses
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from trojax.errors import TrojaxError

JOINT_TYPES = ("fixed", "revolute", "continuous", "prismatic")
GEOM_KINDS = ("box", "sphere", "cylinder", "capsule", "mesh")


@dataclasses.dataclass(frozen=True)
class Geometry:
  """One collision (or, failing that, visual) shape of a link, in the link frame.

  size: box (3,) full side lengths; sphere (1,) radius; cylinder and capsule (2,) radius and
  length of the straight part, along the shape's local z. Meshes carry either a file
  (`mesh_path`, `scale`) or arrays (`vertices` (V,3), `faces` (F,3)) already in the shape frame.
  """

  kind: str
  T_link_geom: np.ndarray  # (4,4)
  size: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
  mesh_path: str | None = None
  scale: np.ndarray = dataclasses.field(default_factory=lambda: np.ones(3))
  vertices: np.ndarray | None = None
  faces: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class Mimic:
  source: str  # name of the joint this one follows
  multiplier: float = 1.0
  offset: float = 0.0


@dataclasses.dataclass(frozen=True)
class JointDesc:
  name: str
  type: str  # one of JOINT_TYPES
  parent: str  # parent link
  child: str  # the link this joint moves
  origin: np.ndarray  # (4,4) T_parent_joint
  axis: np.ndarray  # (3,) unit, in the joint frame
  lower: float = 0.0
  upper: float = 0.0
  mimic: Mimic | None = None
  post: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))  # (4,4) T_joint_child


@dataclasses.dataclass(frozen=True)
class HandDescription:
  """A hand as a tree of links rooted at `root`; the root is the floating wrist."""

  name: str
  source: str  # the file it was read from ('' when generated)
  root: str
  links: tuple[str, ...]  # root first, then topological order (parents before children)
  joints: tuple[JointDesc, ...]  # joints[i] moves links[i + 1]
  geometry: dict[str, tuple[Geometry, ...]]  # link -> shapes (may be empty)

  @property
  def actuated(self) -> tuple[str, ...]:
    """Joints with a free value of their own, in q order (mimic and fixed joints excluded)."""
    return tuple(j.name for j in self.joints if j.type != "fixed" and j.mimic is None)

  def joint(self, name: str) -> JointDesc:
    for j in self.joints:
      if j.name == name:
        return j
    raise TrojaxError(f"hand {self.name!r}: no joint named {name!r}")


def urdf_for_yourdfpy(text: str) -> str:
  """URDF text that yourdfpy can parse: `<capsule>` (not in the URDF spec) becomes `<cylinder>`.

  trojax's own reader keeps capsules; yourdfpy raises `Unknown tag: capsule`, and only the
  kinematics of its model are used, so the swap loses nothing there.
  """
  return text.replace("<capsule", "<cylinder")


# --------------------------------------------------------------------------- shared helpers


def _transform(xyz=(0.0, 0.0, 0.0), R=None) -> np.ndarray:
  T = np.eye(4)
  T[:3, 3] = xyz
  if R is not None:
    T[:3, :3] = R
  return T


def _quat_wxyz_to_R(q) -> np.ndarray:
  w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
  return np.array([
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ])


def _unit_axis(axis, where: str) -> np.ndarray:
  axis = np.asarray(axis, dtype=np.float64)
  n = np.linalg.norm(axis)
  if not np.isfinite(n) or n < 1e-9:
    raise TrojaxError(f"{where}: joint axis {axis.tolist()} has no direction")
  return axis / n


def _topological(name: str, source: str, links: list[str], joints: list[JointDesc],
                 root: str | None) -> tuple[str, tuple[str, ...], tuple[JointDesc, ...]]:
  """Orders links root-first, checking the joints form one tree; keeps only `root`'s subtree."""
  by_child: dict[str, JointDesc] = {}
  for j in joints:
    if j.child in by_child:
      raise TrojaxError(f"{source}: link {j.child!r} has two parent joints "
                        f"({by_child[j.child].name!r}, {j.name!r}): a kinematic loop")
    for end in (j.parent, j.child):
      if end not in links:
        raise TrojaxError(f"{source}: joint {j.name!r} names unknown link {end!r}")
    by_child[j.child] = j
  roots = [l for l in links if l not in by_child]
  if not roots:
    raise TrojaxError(f"{source}: every link has a parent: a kinematic loop")
  if root is None:
    if len(roots) > 1:
      raise TrojaxError(f"{source}: several root links {roots}: not one tree")
    root = roots[0]
  elif root not in links:
    raise TrojaxError(f"{source}: root link {root!r} not in the description")
  children: dict[str, list[JointDesc]] = {}
  for j in joints:
    children.setdefault(j.parent, []).append(j)
  order, ordered_joints, frontier = [root], [], [root]
  while frontier:
    nxt = []
    for parent in frontier:
      for j in children.get(parent, []):
        order.append(j.child)
        ordered_joints.append(j)
        nxt.append(j.child)
    frontier = nxt
  if root == roots[0] and len(order) != len(links):
    missing = sorted(set(links) - set(order))
    raise TrojaxError(f"{source}: links {missing} are not reachable from {root!r}: a kinematic loop")
  kept = {j.name for j in ordered_joints}
  for j in ordered_joints:
    if j.mimic is not None and j.mimic.source not in kept:
      raise TrojaxError(f"{source}: joint {j.name!r} mimics {j.mimic.source!r}, "
                        f"which is not in the hand below {root!r}")
  return root, tuple(order), tuple(ordered_joints)


def _check_file(path: str | os.PathLike, what: str) -> Path:
  path = Path(path)
  if not path.is_file():
    raise TrojaxError(f"{what} {str(path)!r} does not exist")
  return path


# --------------------------------------------------------------------------- URDF


def resolve_mesh_path(filename: str, urdf_dir: Path) -> Path:
  """Resolves `package://pkg/rest`, `file://` and relative mesh paths against the URDF's folder.

  A `package://` URL is looked up in every ancestor folder of the URDF (as `A/pkg/rest` and, for
  descriptions shipped inside their package, as `A/rest`): wheels flatten ROS workspaces.
  """
  if filename.startswith("file://"):
    filename = filename[len("file://"):]
  if filename.startswith("package://"):
    pkg, _, rest = filename[len("package://"):].partition("/")
    for ancestor in (urdf_dir, *urdf_dir.parents):
      for candidate in (ancestor / pkg / rest, ancestor / rest):
        if candidate.is_file():
          return candidate
    return urdf_dir / rest
  path = Path(filename)
  return path if path.is_absolute() else urdf_dir / path


def _urdf_geometry(geom, origin, capsule: bool, urdf_dir: Path, where: str) -> Geometry | None:
  T = np.eye(4) if origin is None else np.asarray(origin, dtype=np.float64)
  if geom.box is not None:
    return Geometry("box", T, np.asarray(geom.box.size, dtype=np.float64))
  if geom.sphere is not None:
    return Geometry("sphere", T, np.array([geom.sphere.radius], dtype=np.float64))
  if geom.cylinder is not None:
    return Geometry("capsule" if capsule else "cylinder", T,
                    np.array([geom.cylinder.radius, geom.cylinder.length], dtype=np.float64))
  if geom.mesh is not None:
    path = resolve_mesh_path(geom.mesh.filename, urdf_dir)
    if not path.is_file():
      raise TrojaxError(f"{where}: mesh file {geom.mesh.filename!r} not found (looked for {str(path)!r})")
    scale = np.ones(3) if geom.mesh.scale is None else np.broadcast_to(
        np.asarray(geom.mesh.scale, dtype=np.float64), (3,)).copy()
    return Geometry("mesh", T, mesh_path=str(path), scale=scale)
  return None


def _capsule_flags(root: ET.Element) -> dict[tuple[str, str, int], bool]:
  """(link, 'collision'|'visual', index) -> whether that shape was written as `<capsule>`."""
  flags = {}
  for link in root.iter("link"):
    for tag in ("collision", "visual"):
      for i, el in enumerate(link.findall(tag)):
        flags[(link.get("name"), tag, i)] = el.find("geometry/capsule") is not None
  return flags


def _urdf_joint(j, source: str) -> JointDesc:
  if j.type not in JOINT_TYPES:
    raise TrojaxError(f"{source}: joint {j.name!r} has type {j.type!r}; trojax supports {JOINT_TYPES}")
  origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=np.float64)
  axis = np.array([1.0, 0.0, 0.0]) if j.axis is None else _unit_axis(j.axis, f"{source}: joint {j.name!r}")
  lower, upper = 0.0, 0.0
  if j.type == "continuous":
    lower, upper = -np.pi, np.pi
  elif j.type != "fixed":
    if j.limit is None or j.limit.lower is None or j.limit.upper is None:
      raise TrojaxError(f"{source}: joint {j.name!r} ({j.type}) has no <limit lower upper>")
    lower, upper = float(j.limit.lower), float(j.limit.upper)
    if not lower <= upper:
      raise TrojaxError(f"{source}: joint {j.name!r} has lower limit {lower} > upper {upper}")
  mimic = None
  if j.mimic is not None and j.type != "fixed":
    mimic = Mimic(j.mimic.joint, float(j.mimic.multiplier if j.mimic.multiplier is not None else 1.0),
                  float(j.mimic.offset if j.mimic.offset is not None else 0.0))
  return JointDesc(j.name, j.type, j.parent, j.child, origin, axis, lower, upper, mimic)


def read_urdf(path: str | os.PathLike, *, root: str | None = None, name: str | None = None) -> HandDescription:
  """Reads a URDF file into a HandDescription; `root` keeps only that link's subtree."""
  import yourdfpy  # host-only dependency, imported where used

  path = _check_file(path, "URDF file")
  text = path.read_text()
  try:
    tree = ET.fromstring(text)
  except ET.ParseError as e:
    raise TrojaxError(f"URDF file {str(path)!r} is not well-formed XML: {e}") from None
  if tree.tag != "robot":
    raise TrojaxError(f"URDF file {str(path)!r}: root element is <{tree.tag}>, expected <robot>")
  _check_joint_types(tree, str(path))
  try:
    urdf = yourdfpy.URDF.load(_io_text(urdf_for_yourdfpy(text)), build_scene_graph=False,
                              load_meshes=False, filename_handler=lambda f: f)
  except Exception as e:  # yourdfpy raises bare exceptions of many kinds on bad input
    raise TrojaxError(f"URDF file {str(path)!r} could not be parsed: {e}") from None
  robot = urdf.robot
  joints = [_urdf_joint(j, str(path)) for j in robot.joints]
  links = [l.name for l in robot.links]
  root, order, joints = _topological(name or robot.name, str(path), links, joints, root)
  capsules = _capsule_flags(tree)
  geometry = {l.name: _link_geometry(l, capsules, path.parent, str(path)) for l in robot.links
              if l.name in order}
  return HandDescription(name or robot.name, str(path), root, order, joints, geometry)


def _check_joint_types(tree: ET.Element, source: str) -> None:
  # yourdfpy accepts any type string; catch unknown ones before they reach the kinematics.
  for j in tree.iter("joint"):
    if j.get("type") not in JOINT_TYPES:
      raise TrojaxError(f"{source}: joint {j.get('name')!r} has type {j.get('type')!r}; "
                        f"trojax supports {JOINT_TYPES}")


def _io_text(text: str):
  import io
  # Bytes, not str: lxml refuses str input that carries an XML encoding declaration.
  return io.BytesIO(text.encode("utf-8"))


def _link_geometry(link, capsules, urdf_dir: Path, source: str) -> tuple[Geometry, ...]:
  """Collision shapes of a link; its visual shapes only when it has no collision shape."""
  for tag, shapes in (("collision", link.collisions), ("visual", link.visuals)):
    out = []
    for i, s in enumerate(shapes):
      g = _urdf_geometry(s.geometry, s.origin, capsules.get((link.name, tag, i), False), urdf_dir,
                         f"{source}: link {link.name!r}")
      if g is not None:
        out.append(g)
    if out:
      return tuple(out)
  return ()


# --------------------------------------------------------------------------- MJCF


def read_mjcf(path: str | os.PathLike, *, root: str | None = None, name: str | None = None) -> HandDescription:
  """Reads an MJCF file through MuJoCo's compiler; bodies become links, equality joints mimic."""
  import mujoco

  path = _check_file(path, "MJCF file")
  try:
    m = mujoco.MjModel.from_xml_path(str(path))
  except Exception as e:
    raise TrojaxError(f"MJCF file {str(path)!r} could not be loaded by MuJoCo: {e}") from None
  body_name = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}" for b in range(m.nbody)]
  joint_name = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) or f"joint{i}" for i in range(m.njnt)]
  mimic = _mjcf_mimic(m, joint_name, str(path))
  links, joints = [], []
  for b in range(1, m.nbody):
    links.append(body_name[b])
    if m.body_parentid[b] != 0:
      joints.append(_mjcf_joint(m, b, body_name, joint_name, mimic, str(path)))
  roots = [body_name[b] for b in range(1, m.nbody) if m.body_parentid[b] == 0]
  if root is None and len(roots) > 1:
    raise TrojaxError(f"{path}: several bodies {roots} hang from the world; name the hand's root")
  root, order, joints = _topological(name or path.stem, str(path), links, joints, root)
  geometry = {body_name[b]: _mjcf_geoms(m, b) for b in range(1, m.nbody) if body_name[b] in order}
  return HandDescription(name or path.stem, str(path), root, order, joints, geometry)


def _mjcf_joint(m, b: int, body_name, joint_name, mimic, source: str) -> JointDesc:
  import mujoco

  T_body = _transform(m.body_pos[b], _quat_wxyz_to_R(m.body_quat[b]))
  ids = [i for i in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])]
  parent, child = body_name[m.body_parentid[b]], body_name[b]
  if not ids:
    return JointDesc(f"{child}_fixed", "fixed", parent, child, T_body, np.array([1.0, 0.0, 0.0]))
  if len(ids) > 1:
    raise TrojaxError(f"{source}: body {child!r} has {len(ids)} joints; trojax needs one joint per body")
  i = ids[0]
  kinds = {int(mujoco.mjtJoint.mjJNT_HINGE): "revolute", int(mujoco.mjtJoint.mjJNT_SLIDE): "prismatic"}
  if int(m.jnt_type[i]) not in kinds:
    raise TrojaxError(f"{source}: joint {joint_name[i]!r} is a free or ball joint; trojax needs hinge or slide")
  kind = kinds[int(m.jnt_type[i])]
  lower, upper = (float(m.jnt_range[i, 0]), float(m.jnt_range[i, 1])) if m.jnt_limited[i] else (-np.pi, np.pi)
  if kind == "revolute" and not m.jnt_limited[i]:
    kind = "continuous"
  # MuJoCo rotates a body about an axis through the joint anchor: move there, rotate, move back.
  anchor = np.asarray(m.jnt_pos[i], dtype=np.float64)
  return JointDesc(joint_name[i], kind, parent, child, T_body @ _transform(anchor),
                   _unit_axis(m.jnt_axis[i], f"{source}: joint {joint_name[i]!r}"), lower, upper,
                   mimic.get(joint_name[i]), _transform(-anchor))


def _mjcf_mimic(m, joint_name, source: str) -> dict[str, Mimic]:
  """`<equality><joint joint1 joint2 polycoef>`: q1 = c0 + c1 q2 becomes a mimic of joint2."""
  import mujoco

  out = {}
  for e in range(m.neq):
    if int(m.eq_type[e]) != int(mujoco.mjtEq.mjEQ_JOINT) or not m.eq_active0[e]:
      continue
    j1, j2 = int(m.eq_obj1id[e]), int(m.eq_obj2id[e])
    c = np.asarray(m.eq_data[e, :5], dtype=np.float64)
    if j2 < 0 or np.any(np.abs(c[2:]) > 1e-12):
      raise TrojaxError(f"{source}: joint equality on {joint_name[j1]!r} is not linear in another joint")
    out[joint_name[j1]] = Mimic(joint_name[j2], float(c[1]), float(c[0]))
  return out


def _mjcf_geoms(m, b: int) -> tuple[Geometry, ...]:
  """Collision geoms (contype or conaffinity set) of body b; its visual geoms when it has none."""
  import mujoco

  G = mujoco.mjtGeom  # compared as ints below: numpy ints and pybind enums do not always hash alike
  ids = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b]
  collide = [g for g in ids if m.geom_contype[g] or m.geom_conaffinity[g]]
  out = []
  for g in collide or ids:
    T, s, t = _transform(m.geom_pos[g], _quat_wxyz_to_R(m.geom_quat[g])), m.geom_size[g], int(m.geom_type[g])
    if t == int(G.mjGEOM_BOX):
      out.append(Geometry("box", T, 2.0 * np.asarray(s[:3], dtype=np.float64)))
    elif t == int(G.mjGEOM_SPHERE):
      out.append(Geometry("sphere", T, np.array([s[0]], dtype=np.float64)))
    elif t in (int(G.mjGEOM_CAPSULE), int(G.mjGEOM_CYLINDER)):
      kind = "capsule" if t == int(G.mjGEOM_CAPSULE) else "cylinder"
      out.append(Geometry(kind, T, np.array([s[0], 2.0 * s[1]], dtype=np.float64)))
    elif t == int(G.mjGEOM_MESH):
      k = m.geom_dataid[g]
      v0, nv, f0, nf = m.mesh_vertadr[k], m.mesh_vertnum[k], m.mesh_faceadr[k], m.mesh_facenum[k]
      out.append(Geometry("mesh", T, vertices=np.array(m.mesh_vert[v0:v0 + nv], dtype=np.float64),
                          faces=np.array(m.mesh_face[f0:f0 + nf], dtype=np.int64)))
    elif t == int(G.mjGEOM_ELLIPSOID):
      # No ellipsoid primitive downstream (MJX cannot collide it with meshes): its bounding sphere.
      out.append(Geometry("sphere", T, np.array([float(np.max(s[:3]))])))
  return tuple(out)


# --------------------------------------------------------------------------- entry point


def read_description(path: str | os.PathLike, *, root: str | None = None,
                     name: str | None = None) -> HandDescription:
  """URDF or MJCF by the document's root element (`<robot>` or `<mujoco>`)."""
  path = _check_file(path, "hand description")
  try:
    tag = ET.parse(path).getroot().tag
  except ET.ParseError as e:
    raise TrojaxError(f"hand description {str(path)!r} is not well-formed XML: {e}") from None
  if tag == "robot":
    return read_urdf(path, root=root, name=name)
  if tag == "mujoco":
    return read_mjcf(path, root=root, name=name)
  raise TrojaxError(f"hand description {str(path)!r}: root element <{tag}> is neither <robot> nor <mujoco>")
