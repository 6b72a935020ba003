"""`mjx`: mujoco.mjx, imported without the notice it prints when the optional warp package is absent.

mujoco-mjx tries to import warp-lang (MuJoCo Warp) when it is first imported and, where it is not
installed, prints "Failed to import warp: No module named 'warp'" and the same for mujoco_warp to
stdout. trojax needs warp only for SimOptions(impl="warp") (the `warp` extra), and check_warp
raises a clear error when that is asked for without it, so on a default install the two lines only
look like a failure. Every trojax module imports mjx from here (`from trojax.sim.mjx_import import
mjx`, inside functions, as before), and imports it from here before brax (which imports mjx).
Other lines MJX prints, and these two when warp is installed but fails to import, still print.
"""

from __future__ import annotations

import contextlib
import io
import sys

ABSENT = "No module named 'warp'"
NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def _import_quietly():
  if "mujoco.mjx" in sys.modules:  # imported already (by the caller): nothing left to hold back
    return sys.modules["mujoco.mjx"]
  out = io.StringIO()
  with contextlib.redirect_stdout(out):
    from mujoco import mjx
  for line in out.getvalue().splitlines():
    if not (line.startswith(NOTICES) and line.endswith(ABSENT)):
      print(line)
  return mjx


mjx = _import_quietly()
