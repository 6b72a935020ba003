"""`python -m trojax.sim demo`: a procedural hand wraps a box on a table; both protocols check the
grasp and three controls they must reject (fingers open, hand 20 cm back, hand in the table), and
the grasp is written as GLB + PNG (hand, object, table, arm proxy)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from trojax.errors import TrojaxError


def scene_meshes(hand, desc, scene, T_world_root, q, *, arm_length: float | None = None,
                 table_size: float | None = None) -> list:
  """Hand links, target, obstacles, the environment's parts and the arm proxy as trimeshes;
  `arm_length` / `table_size` (m) shorten the proxy and crop planes (for close-up pictures)."""
  import trimesh

  from trojax import viz
  from trojax.sim.build import SimOptions

  out = viz.posed_hand_meshes(hand, desc, T_world_root, q) + viz.world_meshes(scene, table_size=table_size)
  if scene.env.kind != "none":
    opt = SimOptions()
    length = opt.arm_length if arm_length is None else arm_length
    T_palm = np.asarray(T_world_root) @ hand.T_root_palm
    cap = trimesh.creation.capsule(height=length, radius=opt.arm_radius)
    T = T_palm.copy()
    T[:3, 3] = T_palm[:3, 3] - T_palm[:3, 2] * (length / 2 + opt.arm_radius + 0.01)
    out.append(viz.placed(cap, T, [90, 90, 90, 120], "arm_proxy"))
  return out


def run_demo(hand_name: str, out: Path) -> None:
  import trojax
  from trojax import viz
  from trojax.hand.library import load_description
  from trojax.scene.scene import Scene
  from trojax.sim.check import check_grasps
  from trojax.sim.grasps import CONTROLS, close_until_contact, procedural_box_grasp, with_controls

  if not hand_name.startswith("procedural:"):
    raise TrojaxError("demo: the wrapped-box grasp is built for procedural hands (procedural:SEED)")
  hand, desc = trojax.load_hand(hand_name), load_description(hand_name)[0]
  mesh, T_obj, T_root = procedural_box_grasp(hand, desc)
  table = Scene.make(mesh, T_obj, env="table")
  q = close_until_contact(hand, T_root, table)
  print(f"hand {hand.name}, box {np.round(mesh.extents, 3)} m, {table.target.mass:.3f} kg")
  # The grasp and the three controls each protocol must reject: what the check tells apart.
  T4, q4 = with_controls(hand, T_root, q)
  for protocol in ("force", "clutter"):
    t0 = time.perf_counter()
    rep = check_grasps(hand, table, T4, q4, protocol=protocol)
    print(f"{protocol} protocol ({time.perf_counter() - t0:.0f} s with compile):")
    for g, what in enumerate(CONTROLS):
      mm = {k: 1e3 * float(getattr(rep, k)[g]) for k in ("displacement", "penetration_object", "penetration_env")}
      print(f"  {what:18s} {rep.names[int(rep.reason[g])]:16s} displacement {mm['displacement']:6.1f} mm, "
            f"contacts {int(rep.contacts[g])}, penetration object {mm['penetration_object']:.1f} mm, "
            f"env {mm['penetration_env']:.1f} mm")
  safe = hand.name.replace(":", "_")
  glb = viz.save_glb(scene_meshes(hand, desc, table, T_root, q), out / f"{safe}_grasp.glb")
  close_up = scene_meshes(hand, desc, table, T_root, q, arm_length=0.04, table_size=0.16)
  png = viz.save_png(close_up, out / f"{safe}_grasp.png", title=f"{hand.name}: wrapped box on a table",
                     views=((20, -30), (5, 0), (85, -90)))
  print(f"wrote {glb}\nwrote {png}")


def main(argv=None) -> int:
  p = argparse.ArgumentParser(prog="python -m trojax.sim", description=__doc__)
  sub = p.add_subparsers(dest="cmd", required=True)
  d = sub.add_parser("demo", help="check a hand-made grasp and write GLB + PNG")
  d.add_argument("--hand", default="procedural:1")
  d.add_argument("--out", type=Path, default=Path("out/sim_demo"))
  args = p.parse_args(argv)
  try:
    run_demo(args.hand, args.out)
  except TrojaxError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  return 0


if __name__ == "__main__":
  sys.exit(main())
