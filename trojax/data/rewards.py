"""Stage-1 rewards (supplementary B.1): power (eq. 1), precision (eq. 2) and the diversity bonus.

  r_power     = w_q |q_t - q_prior|_2 + w_d (dbar_{t-1} - dbar_t)(1 - I_timeout) + w_s I_succ    (1)
  r_precision = r_power - w_p clip((tau_p - dbar_palm) / tau_p, 0, 1)                          (2)

q is normalised per joint to [-1, 1] over its limits before the norm, so w_q means the same for
every hand; q_prior is the hand's rest pose moved PRIOR_CLOSE of the way toward its closing limits
(a relaxed, slightly curled hand). dbar_t: the mean, over the hand's contact links (every link
with collision geometry except the root/palm link), of the link's nearest surface point's
distance to the object cloud; dbar_palm: the same for the palm link alone. I_timeout is 1 on an
episode's last step (the progress term is then dropped, as in eq. 1), I_succ 1 on the last step
of an episode whose grasp held through lifting and perturbation.

Default weights (`RewardConfig`): w_q = -0.01 per step (a posture prior, not a goal: over an
18-step episode about -0.6 for a fully closed hand), w_d = 20 per metre (closing 5 cm of mean distance
is worth 1), w_s = 5 (success dominates), w_p = 0.5 with tau_p = 2 cm (the palm within 2 cm of
the object costs up to 0.5 per step, so a precision policy learns to keep it off), w_touch = 0
(the touch term below is off; touch_eps = 5 mm, touch_fingers = 3 when it is on).

Touch (trojax's addition to eq. 1, `touch_fraction`): on a successful episode's last step,
w_touch x min(n, touch_fingers) / touch_fingers, where n is the number of distinct fingers (the
chains below the palm's first moving joints) with a link within touch_eps of the object in the
saved grasp. On Schunk SVH most stage-1 grasps that the force check rejects are two-finger
pinches that reclosing squeezes out (docs/BENCHMARKS.md); this term pays for a third finger.
It is off by default: over five PPO seeds on Schunk SVH, w_touch = 2 changed the grasps that
held the force check by +37, -26, +3, -4 and -10 (tiny objects, 6 iterations; docs/BENCHMARKS.md),
no effect beyond the spread between seeds.

Diversity (`diversity_bonus`): a ring memory bank of the last BANK features of successful
grasps (per policy); a new success earns w_div x clip(nearest bank distance / div_scale, 0, 1)
(w_div = 1, div_scale = 0.5 in feature units), so repeating a stored grasp earns nothing extra.
The feature: the palm position in the object frame over the object's radius (3), the palm
normal in the object frame (3) and the normalised joint values (J) over sqrt(J) (each block of
comparable size).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

PRIOR_CLOSE = 0.2
BANK = 256


@dataclasses.dataclass(frozen=True)
class RewardConfig:
  w_q: float = -0.01
  w_d: float = 20.0
  w_s: float = 5.0
  w_p: float = 0.5
  tau_p: float = 0.02  # m
  w_div: float = 1.0
  div_scale: float = 0.5
  w_touch: float = 0.0
  touch_eps: float = 0.005  # m
  touch_fingers: int = 3


def power_reward(cfg: RewardConfig, q_norm, q_prior_norm, dbar_prev, dbar, timeout, success):
  """Eq. (1). q_norm, q_prior_norm (J,) in [-1, 1]; dbar_prev, dbar (m); timeout, success bool."""
  posture = cfg.w_q * jnp.linalg.norm(q_norm - q_prior_norm)
  progress = cfg.w_d * (dbar_prev - dbar) * (1.0 - timeout.astype(dbar.dtype))
  return posture + progress + cfg.w_s * success.astype(dbar.dtype)


def palm_penalty(cfg: RewardConfig, dbar_palm):
  """Eq. (2)'s subtracted term: w_p clip((tau_p - dbar_palm) / tau_p, 0, 1)."""
  return cfg.w_p * jnp.clip((cfg.tau_p - dbar_palm) / cfg.tau_p, 0.0, 1.0)


def grasp_reward(cfg: RewardConfig, precision: bool, q_norm, q_prior_norm, dbar_prev, dbar,
                 dbar_palm, timeout, success):
  """r_power, or r_precision when `precision` (a Python bool: one policy per grasp type)."""
  r = power_reward(cfg, q_norm, q_prior_norm, dbar_prev, dbar, timeout, success)
  return r - palm_penalty(cfg, dbar_palm) if precision else r


def touch_fraction(cfg: RewardConfig, finger_dist, chain_of_row, num_chains: int):
  """(F,) finger-link distances (m), (F,) chain index per link -> min(n, touch_fingers) /
  touch_fingers for the n chains with a link within touch_eps."""
  near = (finger_dist <= cfg.touch_eps).astype(finger_dist.dtype)
  touching = jax.ops.segment_max(near, chain_of_row, num_segments=num_chains) > 0.5
  n = jnp.sum(touching.astype(finger_dist.dtype))
  k = max(1, min(cfg.touch_fingers, num_chains))
  return jnp.minimum(n, k) / k


def mean_nearest(points, cloud):
  """(P,3) points, (N,3) cloud -> (P,) distance from each point to its nearest cloud point."""
  d2 = jnp.sum((points[:, None, :] - cloud[None, :, :]) ** 2, axis=-1)
  return jnp.sqrt(jnp.maximum(jnp.min(d2, axis=1), 0.0))


def link_distances(link_points, cloud):
  """(L,P,3) points per link, (N,3) cloud -> (L,) each link's nearest distance to the cloud."""
  return jnp.min(jax.vmap(mean_nearest, in_axes=(0, None))(link_points, cloud), axis=1)


def grasp_feature(T_object_palm, q_norm, radius):
  """(4,4) palm pose in the object frame, (J,) normalised q, object radius -> (6 + J,) feature."""
  J = q_norm.shape[-1]
  return jnp.concatenate([T_object_palm[:3, 3] / radius, T_object_palm[:3, 2],
                          q_norm / jnp.sqrt(jnp.asarray(J, q_norm.dtype))])


# --------------------------------------------------------------------------- the memory bank


def bank_init(feature_size: int, size: int = BANK):
  """An empty bank: features (size, F), filled flags, write cursor."""
  return {"features": jnp.zeros((size, feature_size), jnp.float32), "filled": jnp.zeros(size, bool),
          "cursor": jnp.zeros((), jnp.int32)}


def novelty(cfg: RewardConfig, bank, feature):
  """clip(nearest filled bank distance / div_scale, 0, 1); 1 for an empty bank."""
  d = jnp.linalg.norm(bank["features"] - feature[None, :], axis=-1)
  nearest = jnp.min(jnp.where(bank["filled"], d, jnp.inf))
  return jnp.clip(nearest / cfg.div_scale, 0.0, 1.0)


def ring_add(ring, rows: dict, keep):
  """Write rows[k][i] where keep[i] (K,) into ring[k] at the cursor, in order, overwriting the
  oldest; `ring` holds those arrays plus `filled` (size,) and `cursor` ()."""
  size = ring["filled"].shape[0]
  slot = ring["cursor"] + jnp.cumsum(keep.astype(jnp.int32)) - 1
  slot = jnp.where(keep, slot % size, size)  # size: dropped by the scatters below
  out = dict(ring, **{k: ring[k].at[slot].set(v.astype(ring[k].dtype), mode="drop") for k, v in rows.items()})
  out["filled"] = ring["filled"].at[slot].set(True, mode="drop")
  out["cursor"] = (ring["cursor"] + jnp.sum(keep.astype(jnp.int32))) % size
  return out


def bank_add(bank, features, keep):
  """Append the rows of (K,F) `features` where `keep` (K,) into the bank's ring, in order."""
  return ring_add(bank, {"features": features}, keep)


def diversity_hook(cfg: RewardConfig):
  """A trojax.data.ppo reward hook: bonus w_div x novelty on successful episode ends, scored
  against the bank as it stood before this rollout, then those grasps enter the bank."""

  def hook(bank, transitions):
    feats = transitions.info["feature"]  # (T, E, F)
    success = transitions.metrics["success"] > 0.5
    ends = (transitions.done > 0.5) & success
    T, E, F = feats.shape
    flat = feats.reshape(T * E, F)
    bonus = jax.vmap(lambda f: novelty(cfg, bank, f))(flat).reshape(T, E)
    extra = cfg.w_div * bonus * ends.astype(bonus.dtype)
    return bank_add(bank, flat, ends.reshape(-1)), extra

  return hook
