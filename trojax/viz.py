"""Scenes and hands to GLB (for any glTF viewer) and PNG (matplotlib, so no screen or GL needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trojax.files import atomic_write
from trojax.hand.description import HandDescription
from trojax.hand.features import link_mesh

_PALETTE = np.array([[0.90, 0.45, 0.25], [0.25, 0.55, 0.85], [0.35, 0.75, 0.40], [0.85, 0.75, 0.25],
                     [0.65, 0.40, 0.80], [0.40, 0.80, 0.80]])


def hand_meshes(desc: HandDescription, link_names, T_world_link) -> list:
  """One trimesh per link with geometry, placed in the world and coloured by finger."""
  out = []
  for i, name in enumerate(link_names):
    m = link_mesh(desc, name)
    if m is None:
      continue
    m = m.copy()
    m.apply_transform(np.asarray(T_world_link[i], dtype=np.float64))
    rgb = (_PALETTE[_finger_of(desc, name) % len(_PALETTE)] * 255).astype(np.uint8)
    m.visual.face_colors = np.concatenate([rgb, [255]])
    m.metadata["name"] = name
    out.append(m)
  return out


def posed_hand_meshes(hand, desc: HandDescription, T_world_root, q) -> list:
  """`hand_meshes` at a wrist pose (4,4) and joint values (J,), through the hand's FK."""
  import jax.numpy as jnp

  from trojax.hand.model import jit_forward_kinematics

  T = jit_forward_kinematics(hand, jnp.asarray(T_world_root, jnp.float32), jnp.asarray(q, jnp.float32))
  return hand_meshes(desc, hand.link_names, np.asarray(T))


def _finger_of(desc: HandDescription, link: str) -> int:
  """Index of the root child whose subtree holds `link` (0 for the root)."""
  parent = {j.child: j.parent for j in desc.joints}
  while link in parent and parent[link] != desc.root:
    link = parent[link]
  children = [j.child for j in desc.joints if j.parent == desc.root]
  return children.index(link) + 1 if link in children else 0


def placed(mesh, T, rgba, name: str):
  """A copy of `mesh` moved by T (4,4), coloured `rgba` and named `name`."""
  m = mesh.copy()
  m.apply_transform(T)
  m.visual.face_colors = rgba
  m.metadata["name"] = name
  return m


def world_meshes(scene, *, table_size: float | None = None) -> list:
  """A scene's target ("object"), obstacles ("obstacle{k}") and environment parts ("env{k}") as
  trimeshes in the world; `table_size` (m) crops planes (for close-up pictures)."""
  from trojax.scene.scene import _env_meshes

  out = [placed(scene.target.mesh, scene.T_world_object, [200, 60, 60, 255], "object")]
  out += [placed(o.mesh, T, [120, 120, 160, 255], f"obstacle{k}")
          for k, (o, T) in enumerate(zip(scene.obstacles, scene.T_world_obstacles))]
  for k, (m, T) in enumerate(_env_meshes(scene.env)):
    if table_size is not None and len(m.faces) == 2:  # a plane's rectangle
      m = m.copy()
      m.vertices = np.clip(m.vertices, -table_size / 2, table_size / 2)
    out.append(placed(m, T, [170, 170, 170, 255], f"env{k}"))
  return out


def save_glb(meshes, path) -> Path:
  import trimesh

  scene = trimesh.Scene()
  for k, m in enumerate(meshes):
    scene.add_geometry(m, node_name=m.metadata.get("name", f"mesh{k}"))
  return atomic_write(path, lambda tmp: scene.export(tmp, file_type="glb"))


def save_png(meshes, path, *, title: str = "", views=((25, -60), (80, -90)), max_faces: int = 40000) -> Path:
  """A few matplotlib views of the meshes, shaded by face normal."""
  return save_png_panels([(meshes, "")] * len(views), path, title=title, views=views, max_faces=max_faces)


def save_png_panels(panels, path, *, title: str = "", views=None, view=(25, -60),
                    max_faces: int = 40000, columns: int = 4) -> Path:
  """panels [(meshes, caption)] -> one PNG, a panel each (`views[k]` or `view`), in rows of
  `columns`; each panel framed on its own meshes, thinned to at most `max_faces` faces."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  from mpl_toolkits.mplot3d.art3d import Poly3DCollection

  cols = min(columns, len(panels))
  rows = -(-len(panels) // cols)
  fig = plt.figure(figsize=(5 * cols, 5 * rows))
  shaded = {}  # save_png's views share one mesh list: triangulate and shade it once
  for k, (meshes, caption) in enumerate(panels):
    if id(meshes) not in shaded:
      shaded[id(meshes)] = _triangles(meshes, max_faces)
    tris, colors = shaded[id(meshes)]
    lo, hi = tris.reshape(-1, 3).min(0), tris.reshape(-1, 3).max(0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2 * 1.05
    ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
    ax.add_collection3d(Poly3DCollection(tris, facecolors=colors, edgecolors="none"))
    for setlim, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
      setlim(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(*(view if views is None else views[k]))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    ax.set_title(caption)
  fig.suptitle(title)
  fig.tight_layout()
  out = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
  plt.close(fig)
  return out


def _triangles(meshes, max_faces: int):
  tris, colors = [], []
  total = sum(len(m.faces) for m in meshes)
  stride = max(1, int(np.ceil(total / max_faces)))  # thin huge meshes: a picture, not a render
  light = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
  for m in meshes:
    t = m.triangles[::stride]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    shade = 0.45 + 0.55 * np.abs(n @ light)
    base = np.asarray(m.visual.face_colors[::stride, :3], dtype=np.float64) / 255.0
    tris.append(t)
    colors.append(np.clip(base * shade[:, None], 0, 1))
  return np.concatenate(tris), np.concatenate(colors)
