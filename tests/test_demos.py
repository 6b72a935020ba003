"""The README's demo commands: `python -m trojax.hand demo NAME` (posed hand as GLB + PNG) and
`python -m trojax.sim demo` (a wrapped box and its controls through both protocols, GLB + PNG), and
their input errors. The hand in the GLB is checked link by link against yourdfpy's kinematics of
the same URDF, an implementation independent of trojax's.

The sim demo checks the batch of four that tests/test_sim.py checks (trojax.sim.grasps.
with_controls, the same models), so the run's shared XLA cache can serve one file's programs to
the other (measured: the force program is served either way round, the clutter program only when
the demo compiles it first; docs/BENCHMARKS.md)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import trojax
from trojax.hand.__main__ import demo_pose, main as hand_main
from trojax.hand.features import link_mesh
from trojax.hand.library import load_description
from trojax.hand.model import joint_values
from trojax.sim.grasps import CONTROLS, procedural_box_grasp
from trojax.sim.__main__ import main as sim_main

from hands import yourdfpy_without_mimic


def _placed_vertices(path) -> dict[str, np.ndarray]:
  """{GLB node name: its geometry's vertices (N,3) in the world frame} of a saved scene."""
  glb = trimesh.load(path, force="scene")
  out = {}
  for node in glb.graph.nodes_geometry:
    T_node, geom = glb.graph[node]
    out[node] = trimesh.transform_points(glb.geometry[geom].vertices, T_node)
  return out


def _assert_picture(path) -> None:
  """The PNG is a picture of some size with shaded meshes, not a blank or one-colour canvas."""
  import matplotlib.image

  img = matplotlib.image.imread(trimesh.util.wrap_as_stream(path.read_bytes()))
  assert img.shape[0] > 200 and img.shape[1] > 200
  assert img[..., :3].std() > 0.05


@pytest.mark.parametrize("name", ["procedural:4", "allegro"])
def test_hand_demo_writes_the_posed_hand(name, tmp_path, capsys):
  """Every link with geometry is a GLB node whose vertices are the link's shapes placed by
  yourdfpy's forward kinematics at the demo pose (palm frame = world); the structure printed names
  every moving joint; the PNG is a picture, not a blank canvas."""
  assert hand_main(["demo", name, "--out", str(tmp_path), "--amount", "0.5"]) == 0
  printed = capsys.readouterr().out
  hand = trojax.load_hand(name)
  desc = load_description(name)[0]
  assert all(j.name in printed for j in desc.joints if j.type != "fixed")
  safe = hand.name.replace(":", "_")
  placed = _placed_vertices(tmp_path / f"{safe}.glb")
  q = demo_pose(hand, 0.5)
  assert (q >= hand.lower).all() and (q <= hand.upper).all() and np.abs(q - hand.rest).max() > 0.1
  vals = np.asarray(joint_values(hand, q), np.float64)
  urdf = yourdfpy_without_mimic(desc)
  urdf.update_cfg({j.name: vals[hand.link_names.index(j.child)] for j in desc.joints
                   if j.type != "fixed" and j.name in urdf.actuated_joint_names})
  T_world_root = np.linalg.inv(np.asarray(hand.T_root_palm, np.float64))
  shown = 0
  for link in hand.link_names:
    ref = link_mesh(desc, link)
    if ref is None:
      continue
    ref.apply_transform(T_world_root @ urdf.get_transform(link, desc.root))
    np.testing.assert_allclose(np.sort(placed[link], axis=0), np.sort(ref.vertices, axis=0), atol=2e-5,
                               err_msg=link)
    shown += 1
  assert shown == len(placed) and shown >= 4
  _assert_picture(tmp_path / f"{safe}.png")


def test_demo_input_errors_name_the_input_and_write_nothing(tmp_path, capsys):
  out = tmp_path / "never"
  assert hand_main(["demo", "no_such_hand", "--out", str(out)]) == 2
  assert "no_such_hand" in capsys.readouterr().err
  assert sim_main(["demo", "--hand", "allegro", "--out", str(out)]) == 2
  assert "procedural" in capsys.readouterr().err
  assert not out.exists()


def _demo_rows(printed: str) -> dict[str, list[str]]:
  """{protocol: [reason of each CONTROLS row]} from the sim demo's printed tables."""
  rows, protocol = {}, None
  for line in printed.splitlines():
    if line.endswith("with compile):"):
      protocol = line.split()[0]
      rows[protocol] = []
    elif protocol and line.startswith("  "):
      what = next(w for w in CONTROLS if line.strip().startswith(w))
      rows[protocol].append(line.strip()[len(what):].split()[0])
  return rows


def test_sim_demo_tells_the_grasp_from_its_controls_and_writes_the_scene(tmp_path, capsys):
  """Both protocols keep the wrapped box and reject the controls for the protocol's reason; the
  GLB holds every hand link with geometry clear of the table, the box where procedural_box_grasp
  put it, the table and the arm proxy behind the palm; the PNG is a picture."""
  assert sim_main(["demo", "--hand", "procedural:1", "--out", str(tmp_path)]) == 0
  rows = _demo_rows(capsys.readouterr().out)
  assert rows["force"][:3] == ["success", "displaced", "displaced"], rows
  assert rows["clutter"] == ["success", "not_lifted", "not_lifted", "penetration_env"], rows
  hand, desc = trojax.load_hand("procedural:1"), load_description("procedural:1")[0]
  mesh, T_obj, T_root = procedural_box_grasp(hand, desc)
  placed = _placed_vertices(tmp_path / "procedural_1_grasp.glb")
  links = {n for n in hand.link_names if link_mesh(desc, n) is not None}
  assert set(placed) == links | {"object", "env0", "arm_proxy"}
  np.testing.assert_allclose(np.sort(placed["object"], 0), np.sort(mesh.copy().apply_transform(T_obj).vertices, 0),
                             atol=1e-5)
  assert np.abs(placed["env0"][:, 2]).max() < 1e-9  # the table's top at z = 0
  assert min(placed[n][:, 2].min() for n in links) > -1e-3  # the grasp shown sits on, not in, it
  T_palm = T_root @ np.asarray(hand.T_root_palm, np.float64)
  arm = trimesh.transform_points(placed["arm_proxy"], np.linalg.inv(T_palm))
  assert arm[:, 2].max() < 0 and np.ptp(arm[:, 2]) > 0.1  # a long capsule behind the palm
  _assert_picture(tmp_path / "procedural_1_grasp.png")
