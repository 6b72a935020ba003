"""Test-wide settings: strict rank promotion (as MJX and equinox do), float64 available, and one
XLA compilation cache shared by the run's workers.

Many files compile the same programs (the force check of a procedural hand on a box, IK for the
same hand, the tiny denoiser) from different closures, which the in-memory jit cache cannot
match; XLA's persistent cache keys on the program itself. It lives in a fresh temporary folder per
pytest run (made by the controlling process, inherited by xdist's workers, removed at its exit),
so every run starts cold and no state survives between runs.
"""

import atexit
import os
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")

if "PYTEST_XDIST_WORKER" not in os.environ and "TROJAX_TEST_XLA_CACHE" not in os.environ:
  os.environ["TROJAX_TEST_XLA_CACHE"] = tempfile.mkdtemp(prefix="trojax-test-xla-")
  atexit.register(shutil.rmtree, os.environ["TROJAX_TEST_XLA_CACHE"], True)

import jax  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", os.environ["TROJAX_TEST_XLA_CACHE"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def pytest_make_parametrize_id(config, val, argname):
  """A hand given by file shows as its file name, not this checkout's absolute path, so test ids
  are the same on every machine (and `-k anchored.xml` selects it anywhere)."""
  if isinstance(val, str) and os.sep in val:
    return os.path.basename(val)
  return None
