"""Stage-1 environment speed: control steps per second of trojax.sim.grasp_env.GraspEnv.

  python experiments/bench_grasp_env.py [--hands allegro shadow] [--envs 512 2048]

One jitted vmapped `env.step` (SUBSTEPS physics steps each) per variant, median of --repeats calls
after a compiling one. Variants: the friction cone (the check's elliptic one against the env's
pyramidal default) and the subset's kinds (box, sphere and capsule objects in one subset list
contact pairs for all three kinds; a box-only subset, as the gpu preset's per-kind subsets, for
one). Appends to docs/BENCHMARKS.md (or TROJAX_BENCH_OUT).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402

import trojax  # noqa: E402
from trojax.sim import grasp_env  # noqa: E402
from trojax.sim.build import SimOptions  # noqa: E402

SUBSETS = {"box, sphere, capsule": ("box:0.06,0.05,0.04", "sphere:0.035", "capsule:0.025,0.06"),
           "boxes only": ("box:0.06,0.05,0.04", "box:0.07,0.04,0.05", "box:0.05,0.05,0.08")}
CONES = {"elliptic": SimOptions(iterations=4, ls_iterations=4, cone="elliptic", impratio=10.0),
         "pyramidal": grasp_env.EnvConfig().sim}


def measure(hand, ids, sim: SimOptions, n: int, repeats: int):
  env = grasp_env.GraspEnv(hand, ids, grasp_env.EnvConfig(sim=sim))
  state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), n))
  step = jax.jit(jax.vmap(env.step))
  action = jnp.zeros((n, env.action_size))
  t0 = time.perf_counter()
  state = step(state, action)
  jax.block_until_ready(state.obs)
  compile_s = time.perf_counter() - t0

  def once():
    jax.block_until_ready(step(state, action).obs)

  return benchlib.median_seconds(once, repeats=repeats), compile_s, env.model.npair


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__)
  p.add_argument("--hands", nargs="+", default=["allegro", "shadow"])
  p.add_argument("--envs", nargs="+", type=int, default=[512, 2048])
  p.add_argument("--repeats", type=int, default=5)
  a = p.parse_args(argv)
  rows = []
  for name in a.hands:
    hand = trojax.load_hand(name)
    for n in a.envs:
      for cone, kinds in (("elliptic", "box, sphere, capsule"), ("pyramidal", "box, sphere, capsule"),
                          ("pyramidal", "boxes only")):
        s, compile_s, npair = measure(hand, SUBSETS[kinds], CONES[cone], n, a.repeats)
        rows.append([name, n, cone, kinds, npair, 1e3 * s, n / s, n * grasp_env.SUBSTEPS / s, compile_s])
        print(rows[-1], flush=True)
  text = benchlib.table(["hand", "envs", "cone", "subset kinds", "contact pairs", "ms per control step",
                         "control steps/s", "physics steps/s", "compile s"], rows)
  benchlib.record(f"Stage-1 grasp env ({benchlib.device_name()})", text +
                  f"\n\n{grasp_env.SUBSTEPS} physics steps of 5 ms per control step; Newton, 4 iterations; "
                  "median of repeated calls after a compiling one.")


if __name__ == "__main__":
  main()
