"""The README's demo commands: `python -m trojax.hand demo NAME` (posed hand as GLB + PNG) and the
input errors of `python -m trojax.sim demo`. The hand in the GLB is checked link by link against
yourdfpy's kinematics of the same URDF, an implementation independent of trojax's."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import trojax
from trojax.hand.__main__ import demo_pose, main as hand_main
from trojax.hand.features import link_mesh
from trojax.hand.library import load_description
from trojax.hand.model import joint_values
from trojax.sim.__main__ import main as sim_main

from hands import yourdfpy_without_mimic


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
  glb = trimesh.load(tmp_path / f"{safe}.glb", force="scene")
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
    T_node, geom = glb.graph[link]
    got = trimesh.transform_points(glb.geometry[geom].vertices, T_node)
    np.testing.assert_allclose(np.sort(got, axis=0), np.sort(ref.vertices, axis=0), atol=2e-5, err_msg=link)
    shown += 1
  assert shown == len(glb.graph.nodes_geometry) and shown >= 4
  png = trimesh.util.wrap_as_stream((tmp_path / f"{safe}.png").read_bytes())
  import matplotlib.image

  img = matplotlib.image.imread(png)
  assert img.shape[0] > 200 and img.shape[1] > 200
  assert img[..., :3].std() > 0.05  # shaded meshes, not one colour


def test_demo_input_errors_name_the_input_and_write_nothing(tmp_path, capsys):
  out = tmp_path / "never"
  assert hand_main(["demo", "no_such_hand", "--out", str(out)]) == 2
  assert "no_such_hand" in capsys.readouterr().err
  assert sim_main(["demo", "--hand", "allegro", "--out", str(out)]) == 2
  assert "procedural" in capsys.readouterr().err
  assert not out.exists()
