"""Atomic file writes: a reader never sees half a picture, URDF or plot.

`atomic_write(path, write)` calls `write(tmp)` on a temporary name in the same folder (so the
final os.replace is a same-filesystem rename) and moves it into place; on any error the
temporary file is removed and nothing is left under `path`. tempfile makes its files 0600; the
result gets the permissions a plain open() would give (0666 less the umask), so other users of
a shared machine can read a run's pictures.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def _umask() -> int:
  mask = os.umask(0)
  os.umask(mask)
  return mask


def atomic_write(path, write) -> Path:
  """write(tmp: str) writes the content; -> `path`, in place only once `write` returned."""
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
  os.close(fd)
  try:
    write(tmp)
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, path)
  finally:
    if os.path.exists(tmp):
      os.remove(tmp)
  return path
