"""The closing direction of every actuated joint, and the protocol's start and target joint values.

REFERENCE.md §5 (D(R,O)/T(R,O) check): joints start 25% of the way from q toward their opening
limit and are driven toward targets 15% of the way toward their closing limit, "closing" being the
direction in which the link moves toward the object. The predecessors hard-code that direction
per hand (a link direction table); trojax derives it from the kinematics, the same for every hand:

  For joint j, take the points it moves at the rest pose: the centroid of every graph link (links
  with geometry) and the origin of every leaf link (fingertip frames), in the canonical palm frame
  (+z the palm normal, toward the object). Their velocities v_p = dp/dq_j come from central finite
  differences of the forward kinematics. The inward direction at a point is
  n(p) = normalise(z - r(p)), with r(p) the unit radial direction of p away from the palm's
  normal axis (zero on the axis): toward the space in front of the palm and toward its centre
  line, where the object is. The score  s_j = sum_p v_p . n(p) / sum_p |v_p|  is the motion-
  weighted cosine between the joint's motion and "inward". s_j > 0.4 makes +q closing, s_j < -0.4
  makes -q closing, anything in between (spread/abduction joints, which move links sideways)
  has no closing direction, and neither has a joint whose fastest point moves less than 5 mm/rad
  (twists about a straight finger's own axis: 1-2 mm/rad, against 15-200 for flexion). Such
  joints are held at q in both phases, as the predecessors do for their spread and twist joints.

The rule gives +1 to every procedural flexion joint and 0 to abduction and opposition (checked in
tests/test_sim.py), and, on the library hands, every finger flexion sign docs/HANDS.md records
(Inspire all negative, Barrett med/dist negative, D'Claw mixed per finger) and the thumbs'
opposition joints (Allegro joint_12.0 +, Ability thumb_q1 -, Shadow THJ4 +, LEAP th_cmc +).
Its blind spot: thumb flexion joints whose motion at rest lies in the palm plane (the thumb not
yet opposed) score below the threshold. For the library hands those signs are taken from the
per-hand measurements in docs/HANDS.md (`LIBRARY_SIGNS`, only joints the rule leaves at 0);
for other hands pass `signs=` to the check when the thumb matters.
"""

from __future__ import annotations

import numpy as np

from trojax.errors import TrojaxError

THRESHOLD = 0.4
OPEN_FRACTION = 0.25  # start: q moved this fraction of its distance toward the opening limit
CLOSE_FRACTION = 0.15  # target: q moved this fraction of its distance toward the closing limit
_STEP = 1e-3  # rad (or m), finite-difference step
_STILL = 5e-3  # m/rad: a joint whose fastest point moves slower than this is a twist (no direction)


def closing_scores(hand) -> np.ndarray:
  """(J,) motion-weighted cosine of each joint's motion with the inward direction (see above)."""
  from trojax.hand.model import batch_forward_kinematics

  if hand.features is None:
    raise TrojaxError(f"hand {hand.name!r}: has no link features; load it with trojax.load_hand")
  f = hand.features
  links = np.asarray(f.link_index)[np.asarray(f.mask)]
  centroids = np.asarray(f.centroid)[np.asarray(f.mask)]
  leaves = [i for i in range(hand.num_links) if i not in set(hand.parent)]
  T_palm_root = np.linalg.inv(hand.T_root_palm)
  rest = np.asarray(hand.rest, np.float64)
  J = hand.num_joints
  # Rest, then rest +- step on each joint: one vmapped FK call instead of 2J + 1.
  Q = np.concatenate([rest[None], rest + _STEP * np.eye(J), rest - _STEP * np.eye(J)])
  T_root = np.broadcast_to(np.eye(4, dtype=np.float32), (len(Q), 4, 4))
  T = T_palm_root @ np.asarray(batch_forward_kinematics(hand, T_root, Q.astype(np.float32)),
                               np.float64)  # (2J+1,L,4,4)
  TL = T[:, links]
  c = np.einsum("blij,lj->bli", TL[..., :3, :3], centroids) + TL[..., :3, 3]
  P = np.concatenate([c, T[:, leaves][..., :3, 3]], axis=1)  # (2J+1,N,3)
  radial = P[0] * np.array([1.0, 1.0, 0.0])
  rn = np.linalg.norm(radial, axis=1, keepdims=True)
  radial = np.where(rn > 1e-6, radial / np.maximum(rn, 1e-12), 0.0)
  inward = np.array([0.0, 0.0, 1.0]) - radial
  inward /= np.linalg.norm(inward, axis=1, keepdims=True)
  v = (P[1:J + 1] - P[J + 1:]) / (2 * _STEP)  # (J,N,3) point velocities per joint
  norms = np.linalg.norm(v, axis=2)
  along = np.einsum("jni,ni->j", v, inward)
  return np.where(norms.max(1) < _STILL, 0.0, along / np.maximum(norms.sum(1), 1e-12))


# Thumb flexion signs the rule cannot see at rest, from docs/HANDS.md ("Closing:" per hand).
LIBRARY_SIGNS: dict[str, dict[str, int]] = {
    "allegro": {"joint_14.0": 1, "joint_15.0": 1},
    "allegro_left": {"joint_14.0": 1, "joint_15.0": 1},
    "allegro_mjcf": {"thj2": 1, "thj3": 1},
    "ability": {"thumb_q2": 1},
    "inspire": {"right_hand_thumb_CMC_pitch_joint": -1},
    "schunk_svh": {"right_hand_Thumb_Flexion": 1},
    "shadow": {"thumb_joint4": 1, "thumb_joint5": 1},
    "shadow_mjcf": {"rh_THJ2": 1, "rh_THJ1": 1},
    "leap": {"th_mcp": 1, "th_ipl": 1},
}


def closing_signs(hand) -> np.ndarray:
  """(J,) int: +1 when increasing q closes, -1 when decreasing does, 0 for no closing direction."""
  s = closing_scores(hand)
  signs = np.where(s > THRESHOLD, 1, np.where(s < -THRESHOLD, -1, 0)).astype(np.int32)
  for name, v in LIBRARY_SIGNS.get(hand.name, {}).items():
    if name in hand.joint_names:
      signs[hand.joint_names.index(name)] = v
  return signs


def protocol_targets(hand, q, signs):
  """(..., J) grasp q -> (start, target): 25% toward the opening limit, 15% toward the closing one.

  Works on numpy and jax arrays alike (broadcasting over leading axes).
  """
  lower, upper = np.asarray(hand.lower), np.asarray(hand.upper)
  signs = np.asarray(signs)
  close_limit = np.where(signs > 0, upper, lower)
  target = q + CLOSE_FRACTION * (close_limit - q) * (signs != 0)
  return opened(hand, q, signs, OPEN_FRACTION), target


def opened(hand, q, signs, fraction):
  """(..., J) q moved `fraction` of the way toward each joint's opening limit; joints without a
  closing direction stay. numpy and jax alike; fraction broadcasts against q's leading axes."""
  signs = np.asarray(signs)
  open_limit = np.where(signs > 0, np.asarray(hand.lower), np.asarray(hand.upper))
  return q + fraction * (open_limit - q) * (signs != 0)
