"""Hands the tests run on, random configurations of them, and yourdfpy's model of a URDF hand."""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import yourdfpy

import trojax
from trojax.hand.description import urdf_for_yourdfpy

DATA = Path(__file__).parent / "data"
PROCEDURAL = [f"procedural:{s}" for s in range(20)]
# One procedural hand of each structure PROCEDURAL has, by what the kinematics branch on: finger
# count (2-5), an opposable thumb (f0), a mimic joint (tests/test_procedural.py checks the cover).
# The compile-bound tests run on these: an IK program compiles per hand (7-14 s on 2 cores).
PROCEDURAL_DISTINCT = [f"procedural:{s}" for s in (0, 1, 4, 6, 7, 11, 12, 16)]
FILES = [str(DATA / "mimic_prismatic.urdf"), str(DATA / "anchored.xml")]
LIBRARY = trojax.list_hands()
ALL = PROCEDURAL + FILES + LIBRARY
DISTINCT = PROCEDURAL_DISTINCT + FILES + LIBRARY


def random_configs(hand, n: int, seed: int = 0, dtype=jnp.float64):
  """(n,4,4) wrist poses (any rotation, ~0.3 m translations) and (n,J) joints uniform in limits."""
  rng = np.random.default_rng(seed)
  q = rng.uniform(hand.lower, hand.upper, size=(n, hand.num_joints))
  rot = jax.vmap(trojax.se3.exp_so3)(jnp.asarray(rng.normal(size=(n, 3))))
  T = np.tile(np.eye(4), (n, 1, 1))
  T[:, :3, :3], T[:, :3, 3] = np.asarray(rot), rng.normal(scale=0.3, size=(n, 3))
  return jnp.asarray(T, dtype), jnp.asarray(q, dtype)


def yourdfpy_without_mimic(desc):
  """yourdfpy's model of the URDF with <mimic> removed, so every joint takes a value by name.

  yourdfpy does not follow a mimic of a mimic (Inspire's thumb): here it only checks the
  geometry of the kinematics; tests/test_kinematics.py checks the expansion against the
  declarations.
  """
  root = ET.fromstring(urdf_for_yourdfpy(Path(desc.source).read_text()).encode())
  for j in root.iter("joint"):
    for el in j.findall("mimic"):
      j.remove(el)
  return yourdfpy.URDF.load(io.BytesIO(ET.tostring(root)), build_scene_graph=True, load_meshes=False)
