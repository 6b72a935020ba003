"""Reading descriptions: path resolution, geometry, re-rooting, and a clear error for each bad input."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import trojax
from trojax.hand.description import read_description, resolve_mesh_path
from trojax.hand.features import link_features
from trojax.hand.library import LIBRARY, load_description
from trojax.hand.model import build_hand

from hands import DATA

LINK = '<link name="{0}"><collision><geometry><box size="0.02 0.02 0.02"/></geometry></collision></link>'
JOINT = ('<joint name="{0}" type="{1}"><parent link="{2}"/><child link="{3}"/>'
         '<origin xyz="0.03 0 0"/><axis xyz="0 1 0"/><limit lower="-1" upper="1"/></joint>')


def chain_urdf(n_links: int, joint_type: str = "revolute", extra: str = "") -> str:
  links = "".join(LINK.format(f"l{i}") for i in range(n_links))
  joints = "".join(JOINT.format(f"j{i}", joint_type, f"l{i - 1}", f"l{i}") for i in range(1, n_links))
  return f'<robot name="chain">{links}{joints}{extra}</robot>'


def write(tmp_path, text: str, name: str = "hand.urdf"):
  p = tmp_path / name
  p.write_text(text)
  return p


def test_missing_file(tmp_path):
  with pytest.raises(trojax.TrojaxError, match="does not exist"):
    read_description(tmp_path / "nope.urdf")
  with pytest.raises(trojax.TrojaxError, match="neither a library hand"):
    trojax.load_hand(str(tmp_path / "nope.urdf"))


def test_malformed_xml(tmp_path):
  with pytest.raises(trojax.TrojaxError, match="not well-formed XML"):
    read_description(write(tmp_path, '<robot name="x"><link name="a"></robot>'))
  with pytest.raises(trojax.TrojaxError, match="neither <robot> nor <mujoco>"):
    read_description(write(tmp_path, "<sdf/>"))


def test_kinematic_loop(tmp_path):
  loop = JOINT.format("back", "revolute", "l2", "l0")
  with pytest.raises(trojax.TrojaxError, match="loop"):
    read_description(write(tmp_path, chain_urdf(3, extra=loop)))
  two_parents = JOINT.format("again", "revolute", "l0", "l2")
  with pytest.raises(trojax.TrojaxError, match="two parent joints"):
    read_description(write(tmp_path, chain_urdf(3, extra=two_parents)))


def test_unknown_joint_type(tmp_path):
  with pytest.raises(trojax.TrojaxError, match="type 'planar'"):
    read_description(write(tmp_path, chain_urdf(3, joint_type="planar")))


def test_missing_mesh(tmp_path):
  text = chain_urdf(2).replace('<box size="0.02 0.02 0.02"/>', '<mesh filename="meshes/gone.stl"/>', 1)
  with pytest.raises(trojax.TrojaxError, match="gone.stl"):
    read_description(write(tmp_path, text))


def test_package_and_relative_paths(tmp_path):
  (tmp_path / "pkg" / "meshes").mkdir(parents=True)
  (tmp_path / "pkg" / "meshes" / "m.stl").write_text("solid x\nendsolid x\n")
  urdf_dir = tmp_path / "pkg" / "urdf"
  urdf_dir.mkdir()
  assert resolve_mesh_path("package://pkg/meshes/m.stl", urdf_dir) == tmp_path / "pkg" / "meshes" / "m.stl"
  assert resolve_mesh_path("../meshes/m.stl", urdf_dir).resolve() == tmp_path / "pkg" / "meshes" / "m.stl"


def test_too_many_graph_links(tmp_path):
  desc = read_description(write(tmp_path, chain_urdf(8)))
  hand = build_hand(desc)
  with pytest.raises(trojax.TrojaxError, match="more than max_links=5"):
    link_features(desc, hand, max_links=5)
  assert link_features(desc, hand, max_links=8).mask.all()


def test_nan_and_wrong_length_q():
  hand = trojax.load_hand("procedural:2")
  with pytest.raises(trojax.TrojaxError, match="NaN"):
    trojax.forward_kinematics(hand, jnp.eye(4), jnp.full(hand.num_joints, jnp.nan))
  with pytest.raises(trojax.TrojaxError, match=r"q must have shape"):
    trojax.forward_kinematics(hand, jnp.eye(4), jnp.zeros(hand.num_joints + 1))
  with pytest.raises(trojax.TrojaxError, match=r"T_world_root must have shape"):
    trojax.forward_kinematics(hand, jnp.eye(3), jnp.zeros(hand.num_joints))


def test_capsules_survive_and_visual_fallback():
  desc, _, _ = load_description(str(DATA / "mimic_prismatic.urdf"))
  assert [g.kind for g in desc.geometry["a"]] == ["capsule"]
  assert desc.geometry["b"] == ()


@pytest.mark.parametrize("name", sorted(LIBRARY))
def test_library_hand_structure(name):
  """Arm links are dropped, the palm frame is a rotation, rest is inside the limits."""
  entry = LIBRARY[name]
  hand = trojax.load_hand(name)
  assert hand.link_names[0] == entry.root
  R = hand.T_root_palm[:3, :3]
  np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
  assert np.linalg.det(R) == pytest.approx(1.0)
  assert np.all(hand.rest >= hand.lower) and np.all(hand.rest <= hand.upper)
  assert 0 < hand.features.mask.sum() <= 25
  for dropped in ("forearm", "wrist_base", "rh_wrist", "right_hand_base_link"):
    assert not any(l == dropped or l.startswith(dropped + "_") for l in hand.link_names), dropped


@pytest.mark.parametrize("name", sorted(LIBRARY))
def test_palm_frame_faces_the_fingers(name):
  """At rest the fingertips (leaf links) lie ahead of the palm centre along the palm frame's +x
  (toward the fingers) for the anthropomorphic hands; D'Claw's stand on the +z (grasping) side;
  Barrett's lie flat in the palm plane, fingers 1-2 along +x opposite finger 3 along -x."""
  hand = trojax.load_hand(name)
  T = np.linalg.inv(hand.T_root_palm) @ np.asarray(
      trojax.forward_kinematics(hand, jnp.eye(4), jnp.asarray(hand.rest)))
  leaves = [i for i in range(hand.num_links) if i not in hand.parent]
  tips = T[leaves, :3, 3]
  if name == "dclaw":
    assert tips[:, 2].min() > 0.1
  elif name == "barrett":
    assert tips[:, 0].max() > 0.05 and tips[:, 0].min() < -0.05 and np.abs(tips[:, 2]).max() < 0.04
  else:
    assert tips[:, 0].mean() > 0.04 and abs(tips[:, 2].mean()) < 0.05
