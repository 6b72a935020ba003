"""Forward kinematics throughput: trojax (jit + vmap) against yourdfpy and MuJoCo's C kinematics.

  python experiments/bench_kinematics.py [--hands allegro shadow] [--max-batch 65536]

Configurations per second at batch 1 … 65536 for trojax on the default jax device; yourdfpy and
MuJoCo (`mj_kinematics` in a Python loop over configurations) on the CPU, only where
`--references` is given (they are the CPU baseline; on a GPU box they measure its host CPU).
"""

from __future__ import annotations

import argparse
import io
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402

import trojax  # noqa: E402
from trojax.hand.description import urdf_for_yourdfpy  # noqa: E402


def configs(hand, n: int, seed: int = 0):
  rng = np.random.default_rng(seed)
  q = rng.uniform(hand.lower, hand.upper, size=(n, hand.num_joints)).astype(np.float32)
  T = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
  T[:, :3, 3] = rng.normal(scale=0.3, size=(n, 3))
  return jnp.asarray(T), jnp.asarray(q)


def trojax_rate(hand, batch: int) -> float:
  T, q = configs(hand, batch)
  fk = jax.jit(jax.vmap(trojax.forward_kinematics, in_axes=(None, 0, 0)))
  return batch / benchlib.median_seconds(lambda: fk(hand, T, q).block_until_ready())


def yourdfpy_rate(source: str, hand, n: int = 200) -> float:
  import yourdfpy
  urdf = yourdfpy.URDF.load(io.BytesIO(urdf_for_yourdfpy(Path(source).read_text()).encode()),
                            build_scene_graph=True, load_meshes=False)
  _, q = configs(hand, n)
  names = [n_ for n_ in urdf.actuated_joint_names if n_ in hand.joint_names]
  idx = [hand.joint_names.index(n_) for n_ in names]
  qs = np.asarray(q)[:, idx]

  def run():
    for row in qs:
      urdf.update_cfg(dict(zip(names, row)))
      for link in hand.link_names:
        urdf.get_transform(link, hand.link_names[0])

  return n / benchlib.median_seconds(run, repeats=3)


def mujoco_rate(source: str, hand, n: int = 2000) -> float:
  import mujoco
  if source.endswith(".xml"):
    m = mujoco.MjModel.from_xml_path(source)
  else:
    root = ET.fromstring(urdf_for_yourdfpy(Path(source).read_text()).encode())
    for link in root.iter("link"):
      for tag in ("visual", "collision", "inertial"):
        for el in link.findall(tag):
          link.remove(el)
      ET.SubElement(link, "inertial").extend([ET.Element("mass", value="0.01"), ET.Element(
          "inertia", ixx="1e-6", iyy="1e-6", izz="1e-6", ixy="0", ixz="0", iyz="0")])
    ET.SubElement(ET.SubElement(root, "mujoco"), "compiler", fusestatic="false")
    m = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
  d = mujoco.MjData(m)
  qs = np.random.default_rng(0).uniform(-0.5, 0.5, size=(n, m.nq))

  def run():
    for row in qs:
      d.qpos[:] = row
      mujoco.mj_kinematics(m, d)

  return n / benchlib.median_seconds(run, repeats=3)


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__)
  p.add_argument("--hands", nargs="+", default=["allegro", "shadow"])
  p.add_argument("--max-batch", type=int, default=65536)
  p.add_argument("--references", action="store_true", help="also time yourdfpy and MuJoCo (CPU)")
  args = p.parse_args(argv)
  from trojax.hand.library import load_description
  batches = [b for b in (1, 16, 256, 4096, 65536) if b <= args.max_batch]
  rows = []
  for name in args.hands:
    hand = trojax.load_hand(name)
    desc, _, _ = load_description(name)
    refs = {}
    if args.references:
      if desc.source.endswith(".urdf"):
        refs["yourdfpy"] = yourdfpy_rate(desc.source, hand)
      refs["mujoco C"] = mujoco_rate(desc.source, hand)
    for b in batches:
      rows.append([name, hand.num_links, b, trojax_rate(hand, b)] +
                  [refs.get(k, "-") for k in ("yourdfpy", "mujoco C")])
      print(rows[-1], flush=True)
  text = benchlib.table(["hand", "links", "batch", "trojax configs/s", "yourdfpy configs/s",
                         "MuJoCo C configs/s (1 thread loop)"], rows)
  benchlib.record(f"Forward kinematics ({benchlib.device_name()})", text +
                  "\n\nMedian of repeated calls after a warm-up; float32; one jit program per batch.")


if __name__ == "__main__":
  main()
