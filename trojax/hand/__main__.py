"""`python -m trojax.hand demo NAME`: fetch a hand, pose it, print its structure, write GLB + PNG.

Also `python -m trojax.hand list`. NAME is a library hand, `procedural:SEED` or a URDF/MJCF path.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from trojax.errors import TrojaxError


def demo_pose(hand, amount: float) -> np.ndarray:
  """Each joint moved `amount` of its range from rest toward the limit farther from rest."""
  to_upper = (hand.upper - hand.rest) >= (hand.rest - hand.lower)
  target = np.where(to_upper, hand.upper, hand.lower)
  return hand.rest + amount * (target - hand.rest)


def structure(desc, hand) -> str:
  """The kinematic tree as indented text: link, joint, type, limits, graph membership."""
  joint_of = {j.child: j for j in desc.joints}
  children: dict[str, list[str]] = {}
  for j in desc.joints:
    children.setdefault(j.parent, []).append(j.child)
  graph = {hand.link_names[i] for i, m in zip(hand.features.link_index, hand.features.mask) if m}
  lines = []

  def visit(link: str, depth: int) -> None:
    j = joint_of.get(link)
    if j is None:
      what = "floating wrist (root)"
    elif j.type == "fixed":
      what = f"{j.name}: fixed"
    else:
      lim = f"[{j.lower:+.2f}, {j.upper:+.2f}]"
      mim = f" mimics {j.mimic.source} x{j.mimic.multiplier:g}{j.mimic.offset:+g}" if j.mimic else ""
      what = f"{j.name}: {j.type} {lim}{mim}"
    tag = "" if link in graph else "  (no geometry: not a graph link)"
    lines.append(f"{'  ' * depth}{link}  <- {what}{tag}")
    for c in children.get(link, []):
      visit(c, depth + 1)

  visit(desc.root, 0)
  return "\n".join(lines)


def run_demo(name: str, out: Path, amount: float) -> None:
  from trojax.hand.library import load_description, load_hand
  from trojax import viz

  t0 = time.perf_counter()
  hand = load_hand(name)
  desc, _, _ = load_description(name)
  q = demo_pose(hand, amount)
  print(f"hand {hand.name}: {hand.num_links} links, {hand.num_joints} actuated joints, "
        f"{int(hand.features.mask.sum())} graph links  (loaded in {time.perf_counter() - t0:.1f} s)")
  print(f"source: {desc.source}")
  print(structure(desc, hand))
  print("pose (palm frame = world):", ", ".join(f"{n}={v:+.2f}" for n, v in zip(hand.joint_names, q)))
  meshes = viz.posed_hand_meshes(hand, desc, np.linalg.inv(hand.T_root_palm), q)  # palm frame = world
  safe = hand.name.replace("/", "_").replace(":", "_")
  glb = viz.save_glb(meshes, out / f"{safe}.glb")
  png = viz.save_png(meshes, out / f"{safe}.png", title=f"{hand.name}: rest + {amount:.0%} toward limits")
  print(f"wrote {glb}\nwrote {png}")


def main(argv=None) -> int:
  p = argparse.ArgumentParser(prog="python -m trojax.hand", description=__doc__)
  sub = p.add_subparsers(dest="cmd", required=True)
  d = sub.add_parser("demo", help="pose a hand and write a GLB and a PNG")
  d.add_argument("name", help="library hand, procedural:SEED, or a URDF/MJCF path")
  d.add_argument("--out", type=Path, default=Path("out/hand_demo"), help="output folder")
  d.add_argument("--amount", type=float, default=0.35, help="fraction of each range to move from rest")
  sub.add_parser("list", help="list library hands")
  args = p.parse_args(argv)
  try:
    if args.cmd == "list":
      from trojax.hand.library import LIBRARY
      for h in LIBRARY.values():
        print(f"{h.name:14s} {h.fingers} fingers  asset={h.asset:14s} {h.dropped}")
      return 0
    run_demo(args.name, args.out, args.amount)
  except TrojaxError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  return 0


if __name__ == "__main__":
  sys.exit(main())
