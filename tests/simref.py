"""Shared test fixtures for the data pipeline's sim tests: a closed procedural box grasp, and the
deepest hand/arm-environment contact as C MuJoCo's collision reports it (the reference)."""

from __future__ import annotations

import jax.numpy as jnp
import mujoco
import numpy as np

import trojax
from trojax.data.objects import primitive_id
from trojax.hand.library import load_description
from trojax.hand.model import joint_values
from trojax.scene import Scene
from trojax.sim.build import build_sim
from trojax.sim.check import _mat_to_quat
from trojax.sim.grasps import close_until_contact, procedural_box_grasp


def box_grasp(hand_name: str) -> dict:
  """hand, desc, the box mesh and pose, the wrist pose, q closed until contact, the box's id."""
  hand, desc = trojax.load_hand(hand_name), load_description(hand_name)[0]
  mesh, T_obj, T_root = procedural_box_grasp(hand, desc)
  q = close_until_contact(hand, T_root, Scene.single(mesh, T_obj))
  return dict(hand=hand, desc=desc, mesh=mesh, T_obj=T_obj, T_root=T_root, q=q,
              object_id=primitive_id("box", *mesh.primitive.extents))


def mujoco_env_depths(hand, desc, scene, T_roots, qs) -> np.ndarray:
  """Deepest hand/arm-environment contact depth per grasp (m, >= 0) in the clutter check's model."""
  sim = build_sim(hand, desc, scene, "clutter")
  m, d = sim.model, mujoco.MjData(sim.model)
  body, env = set(map(int, sim.hand_geoms)) | set(map(int, sim.arm_geoms)), set(map(int, sim.env_geoms))
  out = []
  for T, q in zip(T_roots, qs):
    mujoco.mj_resetData(m, d)
    m.body_pos[sim.root_body] = T[:3, 3]
    m.body_quat[sim.root_body] = _mat_to_quat(T[None, :3, :3])[0]
    d.qpos[sim.hand_qpos] = np.asarray(joint_values(hand, jnp.asarray(q)))[sim.hand_links]
    mujoco.mj_forward(m, d)
    deep = [-c.dist for c in d.contact[:d.ncon] if {int(c.geom1), int(c.geom2)} & body
            and {int(c.geom1), int(c.geom2)} & env]
    out.append(max(deep + [0.0]))
  return np.array(out)
