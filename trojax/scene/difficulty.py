"""Difficulty scores of a cluttered-scene grasp (supplementary B.2, eqs. 3-5) and their histograms.

  D_obj = Norm(min(N_power, N_precision))                                         (3)
  D_env^prox = max(0, (exp(-d_min/sigma) - exp(-r_max/sigma)) / (1 - exp(-r_max/sigma)))   (4)
  D_env^enc = fraction of azimuth-elevation bins around the object centre holding an
              environment point within r_max
  D_env = Norm(alpha D_env^prox + (1 - alpha) D_env^enc)                           (5)
  D_avg = (D_obj + D_env) / 2

Choices (the paper leaves them open):
* D_obj: N is the number of PPO optimisation steps a policy needed to reach a 50% success rate on
  the object (stage 1 reports it per policy, or None if it never did); Norm(N) = N / budget,
  with `budget` the PPO run's step budget (the largest N it could report), clipped to
  [1/budget, 1] so that D_obj lies in (0, 1]; 1 when neither policy reached 50%.
* d_min: the smallest distance between an object point and an environment point among the
  environment points within r_max of the object centre (none: D_env^prox = 0).
* sigma = SIGMA = 5 cm, r_max = R_MAX = 20 cm: objects are 5-15 cm and obstacles 4-9 cm, so
  r_max reaches about one obstacle beyond the object's surface; D_env^prox is 0.82 at 1 cm,
  0.36 at 5 cm, 0.12 at 10 cm and 0 from 20 cm on.
* Bins: AZIMUTH_BINS = 12 (30 degrees) x ELEVATION_BINS = 6 bands equally spaced in sin(elevation),
  so every bin covers the same solid angle (4 pi / 72); the object centre is the mean of the
  object points.
* alpha = ALPHA = 0.5; Norm for D_env is the identity: the convex combination of two scores in
  [0, 1] is already in [0, 1], and a dataset-wide rescaling would make one scene's score depend
  on the others.
* The support surface is not environment here: environment points on the plane the object
  rests on (|z - support_z| <= SUPPORT_TOL = 1 mm, support_z = 0 in trojax scenes) are left out
  of both terms (`support_mask`); the table under every object would otherwise put d_min at
  ~0 and D_env^prox at ~1 in every scene, and fill the lower bins. Walls, shelf boards and
  obstacles stay (the bottom rims of obstacles and walls lose their lowest mm only).

The functions take numpy or jax arrays (one scene; jax.vmap them for a batch), compute in the
input's float type and are cheap: one (N,M) distance matrix.

Command line: `python -m trojax.scene.difficulty histograms PATH... --out fig2.png` reads the
columns D_obj, D_env and D_avg (and D_env_prox, D_env_enc where present) from .npz files (PATH a
file or a folder searched recursively) and writes the Fig. 2 histograms as PNG.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from trojax.errors import TrojaxError
from trojax.files import atomic_write

SIGMA = 0.05  # m
R_MAX = 0.20  # m
AZIMUTH_BINS = 12
ELEVATION_BINS = 6
ALPHA = 0.5
SUPPORT_TOL = 1e-3  # m
COLUMNS = ("D_obj", "D_env", "D_avg")
OPTIONAL_COLUMNS = ("D_env_prox", "D_env_enc")


def d_obj(steps_to_half, budget) -> float:
  """Eq. 3: steps_to_half = (N_power, N_precision), each steps to 50% success or None (never);
  None altogether = neither reached it. Norm = N / budget, clipped to [1/budget, 1]."""
  b = float(budget)
  if not (np.isfinite(b) and b >= 1):
    raise TrojaxError(f"budget: expected the PPO step budget (>= 1), got {budget!r}")
  reached = [] if steps_to_half is None else [float(n) for n in steps_to_half if n is not None]
  if any(not np.isfinite(n) or n < 0 for n in reached):
    raise TrojaxError(f"steps_to_half: expected non-negative step counts or None, got {steps_to_half!r}")
  if not reached:
    return 1.0
  return float(np.clip(min(reached) / b, 1.0 / b, 1.0))


def support_mask(env_points, support_z: float = 0.0, tol: float = SUPPORT_TOL):
  """(M,) True for environment points off the support plane z = support_z."""
  p = jnp.asarray(env_points)
  return jnp.abs(p[:, 2] - support_z) > tol


def _inputs(object_points, env_points, mask):
  o, e = jnp.asarray(object_points), jnp.asarray(env_points)
  if o.ndim != 2 or o.shape[-1] != 3 or o.shape[0] == 0:
    raise TrojaxError(f"object_points: expected shape (N, 3) with N > 0, got {o.shape}")
  if e.ndim != 2 or e.shape[-1] != 3:
    raise TrojaxError(f"env_points: expected shape (M, 3), got {e.shape}")
  dtype = jnp.result_type(o.dtype, e.dtype, jnp.float32)
  o, e = o.astype(dtype), e.astype(dtype)
  m = jnp.ones(e.shape[0], bool) if mask is None else jnp.asarray(mask, bool)
  if m.shape != (e.shape[0],):
    raise TrojaxError(f"mask: expected shape ({e.shape[0]},), got {m.shape}")
  return o, e, m


def _near(o, e, m, r_max, centre):
  c = jnp.mean(o, axis=0) if centre is None else jnp.asarray(centre, o.dtype)
  rel = e - c[None, :]
  return c, rel, m & (jnp.sqrt(jnp.sum(rel * rel, axis=1)) <= r_max)


def d_env_prox(object_points, env_points, mask=None, *, sigma: float = SIGMA, r_max: float = R_MAX,
               centre=None):
  """Eq. 4 over the environment points within r_max of the object centre (and in `mask`)."""
  o, e, m = _inputs(object_points, env_points, mask)
  _, _, near = _near(o, e, m, r_max, centre)
  diff = o[:, None, :] - e[None, :, :]
  dist = jnp.sqrt(jnp.sum(diff * diff, axis=-1))
  d_min = jnp.min(jnp.where(near[None, :], dist, jnp.inf), initial=jnp.inf)
  floor = np.exp(-r_max / sigma)
  return jnp.maximum(0.0, (jnp.exp(-d_min / sigma) - floor) / (1.0 - floor)).astype(o.dtype)


def enclosure_bins(rel, *, azimuth_bins: int = AZIMUTH_BINS, elevation_bins: int = ELEVATION_BINS):
  """(M,) bin index of directions rel (M,3): azimuth slices x equal-area elevation bands."""
  r = jnp.sqrt(jnp.sum(rel * rel, axis=1))
  az = jnp.arctan2(rel[:, 1], rel[:, 0])
  s = rel[:, 2] / jnp.where(r > 0, r, 1.0)  # sin(elevation)
  ia = jnp.clip(jnp.floor((az + np.pi) / (2 * np.pi) * azimuth_bins), 0, azimuth_bins - 1).astype(jnp.int32)
  ie = jnp.clip(jnp.floor((s + 1.0) / 2.0 * elevation_bins), 0, elevation_bins - 1).astype(jnp.int32)
  return ie * azimuth_bins + ia


def d_env_enc(object_points, env_points, mask=None, *, r_max: float = R_MAX, azimuth_bins: int = AZIMUTH_BINS,
              elevation_bins: int = ELEVATION_BINS, centre=None):
  """The fraction of azimuth-elevation bins (object centre as origin) holding an environment
  point within r_max (and in `mask`)."""
  o, e, m = _inputs(object_points, env_points, mask)
  _, rel, near = _near(o, e, m, r_max, centre)
  idx = enclosure_bins(rel, azimuth_bins=azimuth_bins, elevation_bins=elevation_bins)
  n = azimuth_bins * elevation_bins
  occupied = jnp.zeros(n, bool).at[idx].max(near)
  return (jnp.sum(occupied) / n).astype(o.dtype)


def d_env(prox, enc, alpha: float = ALPHA):
  """Eq. 5 with Norm = identity: alpha prox + (1 - alpha) enc."""
  if not 0.0 <= alpha <= 1.0:
    raise TrojaxError(f"alpha: expected a weight in [0, 1], got {alpha}")
  return alpha * jnp.asarray(prox) + (1.0 - alpha) * jnp.asarray(enc)


def d_avg(d_object, d_environment):
  """(D_obj + D_env) / 2."""
  return 0.5 * (jnp.asarray(d_object) + jnp.asarray(d_environment))


def scene_difficulty(scene, *, steps_to_half=None, budget=None, support_z: float = 0.0,
                     sigma: float = SIGMA, r_max: float = R_MAX, alpha: float = ALPHA) -> dict[str, float]:
  """D_env^prox, D_env^enc, D_env of a trojax.Scene (support plane left out), and D_obj, D_avg
  when `budget` is given (steps_to_half as for `d_obj`)."""
  o, e = np.asarray(scene.object_points), np.asarray(scene.env_points)
  m = support_mask(e, support_z) if len(e) else None
  prox = float(d_env_prox(o, e, m, sigma=sigma, r_max=r_max)) if len(e) else 0.0
  enc = float(d_env_enc(o, e, m, r_max=r_max)) if len(e) else 0.0
  out = {"D_env_prox": prox, "D_env_enc": enc, "D_env": float(d_env(prox, enc, alpha))}
  if budget is not None:
    out["D_obj"] = d_obj(steps_to_half, budget)
    out["D_avg"] = float(d_avg(out["D_obj"], out["D_env"]))
  return out


# --------------------------------------------------------------------------- Fig. 2


def plot_histograms(values: dict, path, *, bins: int = 20) -> None:
  """One histogram per named array of scores in [0, 1], side by side, written as PNG to `path`."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  if not values:
    raise TrojaxError("values: nothing to plot")
  path = Path(path)
  fig, axes = plt.subplots(1, len(values), figsize=(4 * len(values), 3.2), squeeze=False)
  for ax, (name, v) in zip(axes[0], values.items()):
    v = np.asarray(v, np.float64).ravel()
    v = v[np.isfinite(v)]
    ax.hist(v, bins=bins, range=(0.0, 1.0), color="tab:blue", edgecolor="white")
    ax.set_title(f"{name}  (n={len(v)}, mean {v.mean() if len(v) else float('nan'):.2f})")
    ax.set_xlim(0.0, 1.0)
    ax.set_xlabel("score")
  axes[0][0].set_ylabel("grasps")
  fig.tight_layout()
  try:
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120))
  finally:
    plt.close(fig)


def read_columns(paths) -> dict[str, np.ndarray]:
  """The difficulty columns of every .npz under `paths` (files, or folders searched recursively)."""
  files = []
  for p in map(Path, paths):
    if p.is_dir():
      files += sorted(p.rglob("*.npz"))
    elif p.is_file():
      files.append(p)
    else:
      raise TrojaxError(f"{str(p)!r}: no such file or folder")
  cols: dict[str, list] = {}
  for f in files:
    with np.load(f, allow_pickle=False) as z:
      for c in COLUMNS + OPTIONAL_COLUMNS:
        if c in z.files:
          cols.setdefault(c, []).append(np.asarray(z[c], np.float64).ravel())
  missing = [c for c in COLUMNS if c not in cols]
  if not files or missing:
    raise TrojaxError(f"{', '.join(map(str, paths))}: {len(files)} .npz file(s), none with column(s) "
                      f"{', '.join(missing) if files else ', '.join(COLUMNS)}")
  return {c: np.concatenate(cols[c]) for c in COLUMNS + OPTIONAL_COLUMNS if c in cols}


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(prog="python -m trojax.scene.difficulty", description=__doc__.splitlines()[0])
  sub = ap.add_subparsers(dest="command", required=True)
  h = sub.add_parser("histograms", help="write the Fig. 2 difficulty histograms (PNG)")
  h.add_argument("paths", nargs="+", help=".npz files or dataset folders (columns D_obj, D_env, D_avg)")
  h.add_argument("--out", default="fig2.png", help="PNG to write (default fig2.png)")
  h.add_argument("--bins", type=int, default=20)
  a = ap.parse_args(argv)
  try:
    values = read_columns(a.paths)
    plot_histograms(values, a.out, bins=a.bins)
  except TrojaxError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  print(f"wrote {a.out} ({len(values['D_avg'])} grasps)")
  return 0


if __name__ == "__main__":
  sys.exit(main())
