"""Stage 1: reward terms (eqs. 1-2), the diversity bank, the MJX grasping env and a short PPO run."""

import copy
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from trojax import load_hand
from trojax.data import rewards
from trojax.sim.check import float32

HAND = "procedural:1"
BOX = "box:0.06,0.05,0.07"


# --------------------------------------------------------------------------- rewards


def test_power_and_precision_rewards_equal_equations_1_and_2():
  cfg = rewards.RewardConfig()
  rng = np.random.default_rng(0)
  for _ in range(20):
    q, q0 = rng.uniform(-1, 1, 7), rng.uniform(-1, 1, 7)
    d_prev, d, d_palm = rng.uniform(0, 0.1, 3)
    timeout, succ = bool(rng.integers(2)), bool(rng.integers(2))
    # Eq. (1) and (2) written out in float64 numpy.
    r1 = (cfg.w_q * np.sqrt(np.sum((q - q0) ** 2)) + cfg.w_d * (d_prev - d) * (1 - timeout)
          + cfg.w_s * succ)
    r2 = r1 - cfg.w_p * np.clip((cfg.tau_p - d_palm) / cfg.tau_p, 0, 1)
    args = (jnp.asarray(q), jnp.asarray(q0), jnp.asarray(d_prev), jnp.asarray(d), jnp.asarray(d_palm),
            jnp.asarray(timeout), jnp.asarray(succ))
    np.testing.assert_allclose(rewards.grasp_reward(cfg, False, *args), r1, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rewards.grasp_reward(cfg, True, *args), r2, rtol=1e-12, atol=1e-12)


def test_palm_penalty_is_zero_beyond_the_threshold_and_full_at_contact():
  cfg = rewards.RewardConfig()
  assert float(rewards.palm_penalty(cfg, jnp.asarray(cfg.tau_p * 1.5))) == 0.0
  assert float(rewards.palm_penalty(cfg, jnp.asarray(0.0))) == pytest.approx(cfg.w_p)
  assert float(rewards.palm_penalty(cfg, jnp.asarray(cfg.tau_p / 2))) == pytest.approx(cfg.w_p / 2)


def test_link_distances_match_brute_force():
  rng = np.random.default_rng(1)
  pts, cloud = rng.normal(size=(4, 6, 3)), rng.normal(size=(50, 3))
  ref = np.array([min(np.linalg.norm(p - c) for p in link for c in cloud) for link in pts])
  np.testing.assert_allclose(rewards.link_distances(jnp.asarray(pts), jnp.asarray(cloud)), ref, rtol=1e-10)


def test_diversity_bank_scores_novelty_and_rings():
  cfg = rewards.RewardConfig(div_scale=0.5)
  bank = rewards.bank_init(3, size=4)
  f = jnp.array([1.0, 0.0, 0.0])
  assert float(rewards.novelty(cfg, bank, f)) == 1.0  # empty bank: everything is new
  bank = rewards.bank_add(bank, f[None], jnp.array([True]))
  assert float(rewards.novelty(cfg, bank, f)) == 0.0  # the same grasp again earns nothing
  assert float(rewards.novelty(cfg, bank, jnp.array([1.0, 0.25, 0.0]))) == pytest.approx(0.5)
  # Six more rows into a ring of 4, two of them not kept: the last four kept rows remain.
  rows = jnp.arange(18, dtype=jnp.float32).reshape(6, 3)
  bank = rewards.bank_add(bank, rows, jnp.array([True, False, True, True, False, True]))
  kept = {tuple(map(float, r)) for r, ok in zip(np.asarray(bank["features"]), np.asarray(bank["filled"])) if ok}
  assert kept == {tuple(map(float, rows[i])) for i in (0, 2, 3, 5)}
  assert int(bank["cursor"]) == 1


def test_touch_fraction_counts_distinct_fingers_within_the_threshold():
  cfg = rewards.RewardConfig(touch_eps=0.005, touch_fingers=3)
  chain = jnp.array([0, 0, 1, 1, 2, 3])
  frac = lambda d: float(rewards.touch_fraction(cfg, jnp.asarray(d), chain, 4))
  assert frac([0.1] * 6) == 0.0
  assert frac([0.001, 0.002, 0.1, 0.1, 0.1, 0.1]) == pytest.approx(1 / 3)  # two links, one finger
  assert frac([0.1, 0.004, 0.005, 0.1, 0.1, 0.1]) == pytest.approx(2 / 3)  # eps is inclusive
  assert frac([0.0] * 6) == 1.0  # four fingers count as three
  two = rewards.RewardConfig(touch_fingers=3)  # a two-finger hand can earn the whole term
  assert float(rewards.touch_fraction(two, jnp.zeros(3), jnp.array([0, 1, 1]), 2)) == 1.0


@pytest.mark.parametrize("name", ["procedural:1", "barrett"])
def test_finger_chains_follow_the_link_names(name):
  """Every finger-link group is one finger: its links share the name prefix of the finger."""
  from trojax.sim.grasp_env import finger_chains

  hand = load_hand(name)
  links = np.arange(1, hand.num_links)
  chain, n = finger_chains(hand, links)
  prefix = lambda i: re.match(r"\D*\d+", hand.link_names[i]).group()  # f1_p2 -> f1, finger_2_med_link -> finger_2
  groups = {int(c): {prefix(i) for i in links[chain == c]} for c in np.unique(chain)}
  assert n == 3 and len(groups) == 3
  assert all(len(g) == 1 for g in groups.values()), groups
  assert len(set.union(*groups.values())) == 3


# --------------------------------------------------------------------------- the environment


@pytest.fixture(scope="module")
def env():
  from trojax.sim.grasp_env import EnvConfig, GraspEnv

  # The touch term (off by default) on, so that the episode test below sees it in the reward.
  cfg = EnvConfig(rewards=rewards.RewardConfig(w_touch=2.0))
  return GraspEnv(load_hand(HAND), (BOX, "sphere:0.032", "capsule:0.025,0.035"), cfg)


N = 48  # one batch size for every test below: reset and step compile once for the module


@pytest.fixture(scope="module")
def fns(env):
  with float32():
    return jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


def test_sizes_are_static_and_match_the_arrays(env, fns):
  reset, _ = fns
  with float32():
    s = reset(jax.random.split(jax.random.PRNGKey(0), N))
  assert s.obs.shape == (N, env.observation_size)
  assert env.action_size == 6 + env.hand.num_joints


def test_per_environment_object_matches_a_natively_sized_model(env, fns):
  """MJX with the object's size set per environment collides like C MuJoCo compiled with it:
  after the fingers close on the object, the deepest hand-object contact agrees."""
  from mujoco import mjx

  from trojax.sim.check import _contact
  from trojax.sim.grasp_env import GRASP_STEPS

  reset, step = fns
  with float32():
    s = reset(jax.random.split(jax.random.PRNGKey(3), N))
    for _ in range(GRASP_STEPS):
      s = step(s, jnp.zeros((N, env.action_size)).at[:, 6:].set(1.0))
    # One compile serves every environment: env._model(o) differs only in data.
    deepest = jax.jit(lambda m, d: jnp.min(_contact(mjx.collision(m, d)).dist))
  compared = 0
  for e in range(N):
    o = int(s.info["object"][e])
    with float32():
      m_env = env._model(o)
      d = jax.tree.map(lambda x: x[e], s.pipeline_state)
      mjx_min = float(deepest(m_env, d))
    m = copy.copy(env.model)
    kind, g = int(env.table["kind"][o]), env._obj_geoms
    for k in range(3):
      m.geom_pos[g[k]] = [0, 0, 0] if k == kind else [0, 0, 10.0 * k]
    m.geom_size[g[kind]] = env.table["size"][o]
    m.geom_rbound[g[kind]] = 10.0  # C MuJoCo's broadphase: never cull the pair
    dd = mujoco.MjData(m)
    dd.qpos[:] = np.asarray(d.qpos, np.float64)
    mujoco.mj_forward(m, dd)
    dists = [dd.contact[i].dist for i in range(dd.ncon)]
    if dists and min(dists) < -1e-4:
      compared += 1
      # MJX's and C MuJoCo's box and capsule collision routines differ by a few tenths of a mm
      # (seen up to 0.61 mm since the mimic joints are damped and the fingers land elsewhere);
      # a wrong size (the placeholder is 2 cm, the objects 2.5-3.5 cm) would be off by 5 mm or more.
      assert abs(min(dists) - mjx_min) < 1e-3, (e, min(dists), mjx_min)
    np.testing.assert_allclose(np.asarray(m_env.body_mass)[env._obj_body], env.table["mass"][o], rtol=1e-6)
  assert compared >= 3  # enough closed hands actually pressed on their objects


def test_open_hand_drops_the_object_and_a_closing_hand_can_hold_it(env, fns):
  reset, step = fns
  n = N
  with float32():
    s0 = reset(jax.random.split(jax.random.PRNGKey(1), n))
    outs = {}
    for name, finger in (("open", -1.0), ("close", 1.0)):
      s = s0
      for t in range(env.episode_length):
        a = jnp.zeros((n, env.action_size)).at[:, 6:].set(finger)
        s = step(s, a)
        assert (np.asarray(s.done) == (t == env.episode_length - 1)).all()
      outs[name] = s
  # Fingers held open (the residual pulls the schedule back to the open start): nothing holds
  # against the weight, every object slips out.
  assert float(outs["open"].metrics["success"].sum()) == 0
  assert (np.asarray(outs["open"].metrics["slip"]) > 0.02).all()
  # Fingers pushed shut: some hold (how many depends on the approach), and a success means
  # the object stayed in the hand and rose with it.
  held = np.asarray(outs["close"].metrics["success"]) > 0.5
  assert held.sum() >= 3
  assert (np.asarray(outs["close"].metrics["slip"])[held] <= 0.02).all()
  assert (np.asarray(outs["close"].metrics["rise"])[held] >= 0.02).all()
  # A hand that holds the object touches it; the last step pays w_s plus the touch term on a
  # success and neither otherwise, beside the posture prior (|w_q| x at most 2 sqrt(J)) and no
  # progress term (eq. 1 drops it at the timeout).
  cfg = env.cfg.rewards
  touch, r = np.asarray(outs["close"].info["touch"]), np.asarray(outs["close"].reward)
  assert (touch[held] > 0).all()
  posture = abs(cfg.w_q) * 2 * np.sqrt(env.hand.num_joints) + 1e-5
  assert np.abs(r[held] - cfg.w_s - cfg.w_touch * touch[held]).max() <= posture
  assert np.abs(r[~held]).max() <= posture


def test_an_aim_puts_that_palm_point_where_the_palm_centre_faced_the_object(env):
  from trojax.sim.grasp_env import aimed

  P = np.asarray(env.hand.T_root_palm)
  T = np.asarray(env.table["T_object_root"], np.float64)[:, :5]  # the env's own (aim 0) approaches
  aim = np.array([0.03, -0.01, 0.0])
  T2 = np.asarray(aimed(jnp.asarray(T), aim, P), np.float64)
  palm, palm2 = T @ P, T2 @ P
  np.testing.assert_allclose(palm2[..., :3, :3], palm[..., :3, :3], atol=1e-6)  # same orientation
  point = np.einsum("...ij,j->...i", palm2[..., :3, :3], aim) + palm2[..., :3, 3]
  np.testing.assert_allclose(point, palm[..., :3, 3], atol=1e-6)


def test_closing_prior_is_the_zero_action_episodes_success(env, fns):
  """The calibration's one-program rollout measures what the env's own reset and step loop does
  with the same draws (the palm centre as aim: the env's approaches as they are)."""
  reset, step = fns
  key = jax.random.PRNGKey(5)
  with float32():
    prior = np.asarray(env.closing_prior(np.zeros((1, 3)), key, N))
    s = reset(jax.random.split(key, N))
    for _ in range(env.episode_length):
      s = step(s, jnp.zeros((N, env.action_size)))
  loop = np.asarray(s.metrics["success"])
  assert loop.sum() >= 3  # the closing schedule alone holds some: the comparison means something
  # One program against a loop of jitted steps: XLA may fuse differently, so a marginal episode
  # may flip; more than two of 48 would be a different measurement.
  assert abs(prior[0] * N - loop.sum()) <= 2, (prior[0] * N, loop.sum())


# --------------------------------------------------------------------------- a short PPO run


def test_short_ppo_run_improves_return_and_saves_grasps_that_hold_the_force_check():
  """Ten iterations on a box: the mean return rises, and the grasps kept are rigid wrist poses with
  q in the limits that hold under the force protocol. They were validated in C MuJoCo (float64,
  floating.holds); here MJX (float32, the compiled path every trojax number comes from) checks them
  again, an implementation of the protocol independent of the host loop."""
  from trojax.data import ppo
  from trojax.data.floating import FloatingConfig, floating_grasps
  from trojax.data.objects import scene_object
  from trojax.scene import Scene
  from trojax.sim import check_grasps

  hand = load_hand(HAND)
  cfg = FloatingConfig(iterations=10, seed=0,
                       ppo=ppo.PPOConfig(num_envs=32, unroll_length=18, num_minibatches=4, update_epochs=4,
                                         learning_rate=1e-3, entropy_coef=1e-3, discount=0.97))
  g = floating_grasps(hand, (BOX,), "power", cfg, progress=False)
  ret = np.array([h["episode_return"] for h in g.history])
  assert np.isfinite(ret).all()
  assert ret[-3:].mean() > ret[:3].mean() + 0.2, ret
  assert 1 <= len(g.q) <= g.saved_by_object.sum()
  # Every saved episode is either kept or rejected for one reason (moved, or held but too deep).
  assert g.rejected_by_object.shape == (1, 2) and (g.rejected_by_object >= 0).all()
  assert len(g.q) + g.rejected_by_object.sum() == g.saved_by_object.sum()
  R = g.T_object_root[:, :3, :3]
  np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
  assert (g.q >= hand.lower - 1e-9).all() and (g.q <= hand.upper + 1e-9).all()
  # The palm faces the object: the object's centre lies in front of the palm (+z of the palm).
  palm = g.T_object_root @ np.asarray(hand.T_root_palm)
  centre_in_palm = np.einsum("gji,gj->gi", palm[:, :3, :3], -palm[:, :3, 3])
  assert (centre_in_palm[:, 2] > 0).mean() >= 0.75
  k = min(4, len(g.q))
  rep = check_grasps(hand, Scene.single(scene_object(BOX)), g.T_object_root[:k], g.q[:k], protocol="force")
  # At least 3 of 4: a free object reclosed on is chaotic enough that float32 and float64 part on
  # a marginal grasp (seen: 3 of 4). Unvalidated relaxed saves hold about 1 in 2 on the tiny preset
  # (trojax.data.floating), which would pass this with a chance of about 1 in 3: the test is that
  # the two implementations agree on validated grasps, not that validation selects.
  assert np.asarray(rep.success).sum() >= 3 * k / 4, rep.summary()
  assert (np.asarray(rep.penetration_object) <= 0.005 + 1e-3).all()
