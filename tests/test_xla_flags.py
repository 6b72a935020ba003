"""Training's XLA flags (trojax.train.xla): what goes into XLA_FLAGS, and that it gets there in time."""

import subprocess
import sys

from test_train import subprocess_env

from trojax.train import xla

OFF = f"{xla.FUSION_AUTOTUNER}=false"


def test_flag_added_and_other_flags_kept():
  assert xla.training_flags("") == OFF
  assert xla.training_flags("--xla_force_host_platform_device_count=4") == \
      f"--xla_force_host_platform_device_count=4 {OFF}"


def test_a_flag_the_user_set_wins():
  for user in (f"{xla.FUSION_AUTOTUNER}=true", f"--a=1 {OFF}"):
    assert xla.training_flags(user) == user
  env = {"XLA_FLAGS": f"{xla.FUSION_AUTOTUNER}=true"}
  xla.use_training_flags(env)
  assert env == {"XLA_FLAGS": f"{xla.FUSION_AUTOTUNER}=true"}


# The command line sets the flag before the backend starts, the flag is one this jaxlib parses (XLA
# aborts at backend start on an unknown one), and the user's own flags survive.
ENTRY = """
from jax._src import xla_bridge
from trojax.train.__main__ import main
assert main(["--print-config"]) == 0
import os
assert not xla_bridge.backends_are_initialized()
import jax.numpy as jnp
print(float(jnp.ones(3).sum()), len(__import__("jax").devices()), os.environ["XLA_FLAGS"])
"""


def test_command_line_sets_it_before_the_backend_starts(tmp_path):
  env = subprocess_env(XLA_FLAGS="--xla_force_host_platform_device_count=2")
  res = subprocess.run([sys.executable, "-c", ENTRY], env=env, capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
  assert res.returncode == 0, res.stderr[-3000:]
  total, devices, flags = res.stdout.strip().splitlines()[-1].split(" ", 2)
  assert (float(total), int(devices)) == (3.0, 2)
  assert flags == f"--xla_force_host_platform_device_count=2 {OFF}"


def test_warns_when_too_late(tmp_path):
  late = ("import warnings, jax.numpy as jnp; jnp.ones(1).block_until_ready()\n"
          "from trojax.train import xla\n"
          "with warnings.catch_warnings(record=True) as w:\n"
          "  warnings.simplefilter('always'); xla.use_training_flags()\n"
          "print(len(w), 'no effect' in str(w[0].message) if w else None)")
  env = subprocess_env()
  env.pop("XLA_FLAGS", None)
  res = subprocess.run([sys.executable, "-c", late], env=env, capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
  assert res.returncode == 0, res.stderr[-3000:]
  assert res.stdout.split() == ["1", "True"]
