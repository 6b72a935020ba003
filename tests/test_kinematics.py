"""Forward kinematics against yourdfpy (float64) and MuJoCo's C kinematics; jit, grad, mimic."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from trojax.hand.description import urdf_for_yourdfpy
from trojax.hand.library import load_description
from trojax.hand.model import (batch_forward_kinematics as batch_fk, build_hand, forward_kinematics,
                               joint_values)

from hands import ALL as HANDS, DATA, random_configs, yourdfpy_without_mimic


@pytest.fixture(scope="module", params=HANDS)
def loaded(request):
  desc, rest, T_root_palm = load_description(request.param)
  return desc, build_hand(desc, rest=rest, T_root_palm=T_root_palm)


def all_joint_values(desc, hand, q) -> list[dict[str, float]]:
  """Every non-fixed joint's value (mimic expanded) by name, from trojax's expansion, for each
  row of q (B, J). One jitted call for the batch: op by op, 100 configs cost seconds a hand."""
  vals = np.asarray(jax.jit(jax.vmap(joint_values, in_axes=(None, 0)))(hand, jnp.atleast_2d(q)))
  col = {j.name: hand.link_names.index(j.child) for j in desc.joints if j.type != "fixed"}
  return [{n: float(row[i]) for n, i in col.items()} for row in vals]


def test_matches_yourdfpy(loaded):
  desc, hand = loaded
  if not desc.source.endswith(".urdf"):
    return  # MJCF: yourdfpy reads no MJCF; MuJoCo's kinematics are the reference below
  urdf = yourdfpy_without_mimic(desc)
  T_world_root, q = random_configs(hand, 100)
  # On the host once: indexing a device array per link and config dispatches a program each time.
  fk = np.asarray(batch_fk(hand, T_world_root, q))
  for b, vals in enumerate(all_joint_values(desc, hand, q)):
    urdf.update_cfg({n: vals[n] for n in urdf.actuated_joint_names if n in vals})
    for i, link in enumerate(hand.link_names):
      ref = np.asarray(T_world_root[b]) @ urdf.get_transform(link, desc.root)
      assert np.abs(fk[b, i, :3, 3] - ref[:3, 3]).max() < 1e-6, (link, b)
      assert rotation_error(fk[b, i, :3, :3], ref[:3, :3]) < 1e-6, (link, b)


def test_mimic_expansion_follows_declarations(loaded):
  """Every mimic joint's value equals multiplier * (its declared source's value) + offset."""
  desc, hand = loaded
  _, q = random_configs(hand, 5, seed=3)
  for b, vals in enumerate(all_joint_values(desc, hand, q)):
    for j in desc.joints:
      if j.mimic is not None:
        assert vals[j.name] == pytest.approx(j.mimic.multiplier * vals[j.mimic.source] + j.mimic.offset,
                                             abs=1e-12)
    actuated = dict(zip(hand.joint_names, np.asarray(q[b])))
    assert all(vals[n] == pytest.approx(v, abs=1e-12) for n, v in actuated.items())


def test_chain_base_is_the_roots_child_above_each_link(loaded):
  """Walking the description's joints (by link name) up from each link reaches the root through
  chain_base(i): a child of the root that is i or one of its ancestors."""
  desc, hand = loaded
  parent_of = {j.child: j.parent for j in desc.joints}
  root = hand.link_names[0]
  assert hand.chain_base(0) == 0
  for i in range(1, hand.num_links):
    path, name = [], hand.link_names[i]
    while name != root:
      path.append(name)
      name = parent_of[name]
    assert hand.link_names[hand.chain_base(i)] == path[-1], hand.link_names[i]


def rotation_error(R1, R2) -> float:
  c = np.clip((np.trace(R1.T @ R2) - 1.0) / 2.0, -1.0, 1.0)
  return float(np.arccos(c)) if c < 1 - 1e-15 else float(np.linalg.norm(R1 - R2))


def mujoco_model(desc):
  """MuJoCo's own model of the description: MJCF as is; URDF with geometry stripped.

  Stripping keeps the kinematics (origins, axes) and spares mesh loading; every link gets an
  inertial so MuJoCo keeps geometry-less links as bodies, and static fusion is off.
  """
  if desc.source.endswith(".xml"):
    return mujoco.MjModel.from_xml_path(desc.source)
  root = ET.fromstring(urdf_for_yourdfpy(Path(desc.source).read_text()).encode())
  for link in root.iter("link"):
    for tag in ("visual", "collision", "inertial"):
      for el in link.findall(tag):
        link.remove(el)
    ET.SubElement(link, "inertial").extend([
        ET.Element("mass", value="0.01"),
        ET.Element("inertia", ixx="1e-6", iyy="1e-6", izz="1e-6", ixy="0", ixz="0", iyz="0")])
  for j in root.iter("joint"):
    for el in j.findall("mimic"):
      j.remove(el)
  ET.SubElement(ET.SubElement(root, "mujoco"), "compiler", fusestatic="false", discardvisual="false")
  return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def test_matches_mujoco(loaded):
  desc, hand = loaded
  m = mujoco_model(desc)
  d = mujoco.MjData(m)
  _, q = random_configs(hand, 100, seed=1)
  root_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, desc.root)
  if root_body < 0:  # MuJoCo's URDF import names the root after the robot in some versions
    pytest.fail(f"MuJoCo has no body named {desc.root!r}")
  fk = np.asarray(jax.jit(jax.vmap(forward_kinematics, in_axes=(None, None, 0)))(hand, jnp.eye(4), q))
  for b, vals in enumerate(all_joint_values(desc, hand, q)):
    for name, v in vals.items():
      jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
      d.qpos[m.jnt_qposadr[jid]] = v
    mujoco.mj_kinematics(m, d)
    T_world_root = np.eye(4)
    T_world_root[:3, :3], T_world_root[:3, 3] = d.xmat[root_body].reshape(3, 3), d.xpos[root_body]
    T_root_world = np.linalg.inv(T_world_root)
    for i, link in enumerate(hand.link_names):
      bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, link)
      T = np.eye(4)
      T[:3, :3], T[:3, 3] = d.xmat[bid].reshape(3, 3), d.xpos[bid]
      ref = T_root_world @ T
      assert np.abs(fk[b, i, :3, 3] - ref[:3, 3]).max() < 1e-6, (link, b)
      assert rotation_error(fk[b, i, :3, :3], ref[:3, :3]) < 1e-6, (link, b)


def test_jit_equals_eager_and_batches(loaded):
  _, hand = loaded
  T, q = random_configs(hand, 4, seed=2)
  eager = np.stack([np.asarray(forward_kinematics(hand, T[b], q[b])) for b in range(4)])
  jitted = np.asarray(batch_fk(hand, T, q))
  np.testing.assert_allclose(jitted, eager, atol=1e-12)


def test_jacobian_matches_finite_differences(loaded):
  _, hand = loaded
  T, q = random_configs(hand, 1, seed=4)
  lo, hi = hand.lower + 1e-3, hand.upper - 1e-3
  q0 = jnp.asarray(np.clip(np.asarray(q[0]), lo, hi))

  def positions(q):
    return forward_kinematics(hand, T[0], q)[:, :3, 3]

  # Each evaluation jitted once: op-by-op FK for 2J perturbations cost ~10 s a hand.
  J = np.asarray(jax.jit(jax.jacfwd(positions))(q0))
  Jr = np.asarray(jax.jit(jax.jacrev(positions))(q0))
  eps = 1e-6
  step = eps * np.eye(hand.num_joints)
  p = np.asarray(jax.jit(jax.vmap(positions))(jnp.concatenate([q0[None] + step, q0[None] - step])))
  fd = np.moveaxis((p[:hand.num_joints] - p[hand.num_joints:]) / (2 * eps), 0, -1)
  np.testing.assert_allclose(J, fd, atol=1e-6)
  np.testing.assert_allclose(Jr, J, atol=1e-10)


def test_mimic_joints_follow_source():
  desc, _, _ = load_description(str(DATA / "mimic_prismatic.urdf"))
  hand = build_hand(desc)
  assert hand.joint_names == ("j1", "j3")  # j2 mimics j1 and is not actuated
  vals, = all_joint_values(desc, hand, jnp.array([0.4, 0.01]))
  assert vals["j2"] == pytest.approx(0.7 * 0.4 + 0.1)
  mj, _, _ = load_description(str(DATA / "anchored.xml"))
  hand = build_hand(mj)
  assert hand.joint_names == ("a1", "slide")
  vals, = all_joint_values(mj, hand, jnp.array([0.5, 0.01]))
  assert vals["a2"] == pytest.approx(0.1 + 0.8 * 0.5)
