"""MJX imported through trojax prints nothing about the optional warp package being absent.

Each case runs in a fresh interpreter in which `import warp` fails the way it does where warp-lang
is not installed (or, in the last case, the way a broken install does), since this process has
mjx imported already and the test extra installs warp.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

BLOCK = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
  def find_spec(self, name, path, target=None):
    if name == "warp" or name.startswith("warp."):
      raise {error}
sys.meta_path.insert(0, Block())
"""
ABSENT = "ModuleNotFoundError(\"No module named 'warp'\", name='warp')"


def run(body: str, error: str = ABSENT) -> str:
  code = BLOCK.format(error=error) + body
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
  assert out.returncode == 0, out.stderr
  return out.stdout


def test_plain_mjx_import_prints_the_notice():
  """The premise: without trojax, mujoco.mjx prints it (else the tests below prove nothing)."""
  assert "Failed to import warp: No module named 'warp'" in run("import mujoco.mjx")


@pytest.mark.parametrize("body", ["from trojax.sim.mjx_import import mjx\nassert callable(mjx.put_model)",
                                  "import trojax.sim.grasp_env"])
def test_trojax_holds_back_the_absent_warp_notice(body):
  out = run(body)
  assert "Failed to import" not in out, out


def test_a_broken_warp_install_is_still_reported():
  out = run("from trojax.sim.mjx_import import mjx",
            error="ImportError('libcuda.so.1: cannot open shared object file')")
  assert "Failed to import warp: libcuda.so.1: cannot open shared object file" in out, out
