"""trojax.data.ppo: learns the toy point mass; GAE, tanh-Gaussian, normaliser and surrogate against
their definitions; the reward hook's extra reward reaches the advantages; auto-reset and metrics."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from trojax.data import ppo
from trojax.data.ppo_toy import PointMass
from trojax.errors import TrojaxError

SMALL = ppo.PPOConfig(num_envs=8, unroll_length=20, num_minibatches=4, update_epochs=1,
                      policy_hidden=(16,), value_hidden=(16,), reward_scaling=2.0)


def reference_gae(r, v, nv, term, done, discount, lam):
  adv, acc = np.zeros_like(r), np.zeros_like(r[0])
  for t in reversed(range(r.shape[0])):
    delta = r[t] + discount * (1.0 - term[t]) * nv[t] - v[t]
    acc = delta + discount * lam * (1.0 - done[t]) * acc
    adv[t] = acc
  return adv, adv + v


def test_gae_matches_float64_loop_with_terminations_and_truncations():
  rng = np.random.default_rng(0)
  T, B = 9, 6
  r, v, nv = (rng.normal(size=(T, B)) for _ in range(3))
  done = (rng.uniform(size=(T, B)) < 0.3).astype(np.float64)
  trunc = done * (rng.uniform(size=(T, B)) < 0.5)
  term = done * (1.0 - trunc)
  f32 = lambda x: jnp.asarray(x, jnp.float32)
  adv, tgt = ppo.gae(f32(r), f32(v), f32(nv), f32(term), f32(done), discount=0.97, gae_lambda=0.9)
  ref_adv, ref_tgt = reference_gae(r, v, nv, term, done, 0.97, 0.9)
  assert adv.dtype == jnp.float32
  np.testing.assert_allclose(np.asarray(adv), ref_adv, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(np.asarray(tgt), ref_tgt, rtol=1e-5, atol=1e-5)


def test_gae_targets_equal_brax_without_truncation():
  losses = pytest.importorskip("brax.training.agents.ppo.losses")
  rng = np.random.default_rng(1)
  T, B = 8, 4
  r, v = rng.normal(size=(T, B)), rng.normal(size=(T, B))
  boot = rng.normal(size=(B,))
  term = (rng.uniform(size=(T, B)) < 0.25).astype(np.float64)
  nv = np.concatenate([v[1:], boot[None]])  # without resets V(next_obs_t) is V(obs_{t+1})
  f32 = lambda x: jnp.asarray(x, jnp.float32)
  _, tgt = ppo.gae(f32(r), f32(v), f32(nv), f32(term), f32(term), discount=0.95, gae_lambda=0.9)
  vs, _ = losses.compute_gae(truncation=f32(0 * term), termination=f32(term), rewards=f32(r), values=f32(v),
                             bootstrap_value=f32(boot), lambda_=0.9, discount=0.95)
  np.testing.assert_allclose(np.asarray(tgt), np.asarray(vs), rtol=1e-5, atol=1e-5)


def test_tanh_normal_log_prob_is_change_of_variables_and_integrates_to_one():
  rng = np.random.default_rng(2)
  loc, scale = rng.normal(size=(5, 3)), rng.uniform(0.2, 1.5, size=(5, 3))
  x = loc + scale * rng.normal(size=(5, 3))
  y = np.tanh(x)
  ref = np.sum(-0.5 * ((x - loc) / scale) ** 2 - np.log(scale * math.sqrt(2 * math.pi)) - np.log(1 - y ** 2), -1)
  got = ppo.tanh_normal_log_prob(*(jnp.asarray(a, jnp.float32) for a in (loc, scale, x)))
  np.testing.assert_allclose(np.asarray(got), ref, rtol=1e-5, atol=1e-5)
  # in 1-D: the density of y in (-1, 1) integrates to 1, and brax's entropy estimate is unbiased
  yg = np.linspace(-1 + 1e-7, 1 - 1e-7, 400_001)
  lp = np.asarray(ppo.tanh_normal_log_prob(jnp.full((yg.size, 1), 0.3), jnp.full((yg.size, 1), 0.6),
                                           jnp.asarray(np.arctanh(yg)[:, None])), np.float64)
  p = np.exp(lp)
  np.testing.assert_allclose(np.trapezoid(p, yg), 1.0, atol=1e-4)
  keys = jax.random.split(jax.random.key(0), 20_000)
  est = jax.vmap(lambda k: ppo.tanh_normal_entropy(jnp.full((1,), 0.3), jnp.full((1,), 0.6), k))(keys)
  np.testing.assert_allclose(float(jnp.mean(est)), -np.trapezoid(p * lp, yg), atol=0.01)


def test_normalizer_merge_matches_numpy_on_concatenated_data():
  rng = np.random.default_rng(3)
  a = rng.normal(1.0, 2.0, size=(100, 3))
  b = rng.normal(-3.0, 0.5, size=(7, 5, 3))
  norm = ppo.normalizer_init(3)
  x = jnp.asarray([[1.0, -2.0, 30.0]], jnp.float32)
  np.testing.assert_allclose(np.asarray(ppo.normalize(norm, x)), [[1.0, -2.0, 5.0]])  # fresh: identity, clip
  for batch in (a, b):
    norm = ppo.normalizer_update(norm, jnp.asarray(batch, jnp.float32))
  data = np.concatenate([a, b.reshape(-1, 3)])
  assert float(norm.count) == data.shape[0]
  np.testing.assert_allclose(np.asarray(norm.mean), data.mean(0), rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(np.asarray(ppo.normalizer_std(norm)) ** 2, data.var(0), rtol=1e-5)
  z = np.asarray(ppo.normalize(norm, jnp.asarray(data, jnp.float32)))
  np.testing.assert_allclose(z, np.clip((data - data.mean(0)) / data.std(0), -5, 5), rtol=1e-4, atol=1e-4)


def test_clipped_surrogate_is_its_definition():
  ratio = jnp.asarray([0.5, 1.0, 1.5, 1.5, 0.5, 0.9], jnp.float32)
  adv = jnp.asarray([1.0, 2.0, 1.0, -1.0, -1.0, -2.0], jnp.float32)
  # min(r A, clip(r, 0.8, 1.2) A): unclipped below for A > 0 and above for A < 0
  np.testing.assert_allclose(np.asarray(ppo.clipped_surrogate(ratio, adv, 0.2)),
                             [0.5, 2.0, 1.2, -1.5, -0.8, -1.8], rtol=1e-6)


def _capture_hook(h, tr):
  """Adds the constant h["c"] to every reward, counts its calls and keeps the transitions."""
  assert tr.obs.shape == (20, 8, 6) and tr.action.shape == (20, 8, 2) and isinstance(tr.info, dict)
  return {"c": h["c"], "n": h["n"] + 1, "tr": tr}, jnp.full(tr.reward.shape, h["c"], jnp.float32)


@pytest.fixture(scope="module")
def collect():
  """One compiled collect for PointMass(8) x SMALL; run(c) collects with constant extra reward c."""
  env = PointMass(episode_length=8)
  fn = ppo.make_collect(env, SMALL, _capture_hook)
  hook = lambda c: {"c": jnp.asarray(c, jnp.float32), "n": jnp.zeros((), jnp.int32), "tr": None}
  return lambda c: fn(ppo.init(env, SMALL, jax.random.key(0), hook=hook(c)))


def test_reward_hook_extra_reward_enters_advantages_and_targets(collect):
  c = 0.5
  s0, base, m0 = collect(0.0)
  s1, plus, m1 = collect(c)
  assert int(s1.hook["n"]) == 1
  np.testing.assert_allclose(np.asarray(plus.values), np.asarray(base.values))  # same rollout and nets
  np.testing.assert_array_equal(np.asarray(s1.hook["tr"].obs), np.asarray(s0.hook["tr"].obs))
  done = np.asarray(s0.hook["tr"].done)
  # GAE is linear in the rewards: the difference is GAE of the scaled constant with zero values
  ref, _ = reference_gae(np.full((20, 8), SMALL.reward_scaling * c), np.zeros((20, 8)), np.zeros((20, 8)),
                         done, done, SMALL.discount, SMALL.gae_lambda)
  assert done.sum() == 16 and np.abs(ref).min() > 0.9  # two episode ends inside the unroll
  np.testing.assert_allclose(np.asarray(plus.advantages - base.advantages), ref, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(np.asarray(plus.targets - base.targets), ref, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(np.asarray(plus.reward - base.reward), c, rtol=1e-6)
  assert float(m1["extra_reward_mean"]) == pytest.approx(c) and float(m0["extra_reward_mean"]) == 0.0
  with pytest.raises(TrojaxError, match="extra_reward has shape"):
    env = PointMass(episode_length=8)
    ppo.make_collect(env, SMALL, lambda h, tr: (h, jnp.zeros((20,), jnp.float32)))(
        ppo.init(env, SMALL, jax.random.key(0)))


def test_auto_reset_fresh_keys_and_terminal_metrics(collect):
  state, _, m = collect(0.0)
  tr = state.hook["tr"]
  obs, done = np.asarray(tr.obs), np.asarray(tr.done)
  np.testing.assert_array_equal(done, np.tile((np.arange(20) % 8 == 7)[:, None], (1, 8)))
  assert np.all(np.asarray(tr.truncation) == 0)
  target = obs[..., 4:6] + obs[..., :2]
  # each new episode starts at rest with a fresh target (a fresh reset key per env and episode)
  np.testing.assert_allclose(obs[[0, 8, 16], :, 2:4], 0.0)
  assert np.all(np.abs(target[8] - target[7]).max(-1) > 1e-3) and np.all(np.abs(target[16] - target[8]).max(-1) > 1e-3)
  np.testing.assert_allclose(target[1:8], np.broadcast_to(target[:1], (7, 8, 2)), atol=1e-5)
  # next_obs is the final observation, not the reset one
  assert np.all(np.abs(np.asarray(tr.next_obs)[7] - obs[8]).max(-1) > 1e-3)
  np.testing.assert_allclose(np.asarray(tr.next_obs)[:7], obs[1:8], atol=1e-6)
  # terminal sums of the metrics over the 16 finished episodes
  assert float(m["episodes"]) == 16.0
  np.testing.assert_allclose(float(m["terminal_sum/success"]), np.asarray(tr.metrics["success"])[done > 0].sum())
  np.testing.assert_allclose(np.asarray(m["terminal_sum/success_by_quadrant"]),
                             np.asarray(tr.metrics["success_by_quadrant"])[done > 0].sum(0))
  np.testing.assert_allclose(float(m["terminal_sum/distance"]),
                             np.asarray(tr.metrics["distance"])[done > 0].sum(), rtol=1e-5)
  returns = np.asarray(tr.reward)[:16].reshape(2, 8, 8).sum(1)  # (episode, env)
  np.testing.assert_allclose(float(m["episode_return"]), returns.mean(), rtol=1e-5)
  # the 4 unfinished steps of the third episode are carried into the next rollout
  np.testing.assert_allclose(np.asarray(state.episode_return), np.asarray(tr.reward)[16:].sum(0), rtol=1e-5)


def test_truncation_is_read_from_brax_time_limit():
  from brax.envs.wrappers.training import EpisodeWrapper
  env = EpisodeWrapper(PointMass(episode_length=1000, by_quadrant=False), episode_length=8, action_repeat=1)
  hook = lambda h, tr: (tr, jnp.zeros_like(tr.reward))
  state, _, _ = ppo.make_collect(env, SMALL, hook)(ppo.init(env, SMALL, jax.random.key(0)))
  np.testing.assert_array_equal(np.asarray(state.hook.truncation), np.asarray(state.hook.done))
  assert np.asarray(state.hook.done).sum() == 16


def test_config_errors():
  with pytest.raises(TrojaxError, match="num_minibatches"):
    ppo.init(PointMass(), ppo.PPOConfig(num_envs=6, unroll_length=5, num_minibatches=4), jax.random.key(0))
  with pytest.raises(TrojaxError, match="policy_hidden"):
    ppo.make_iteration(PointMass(), ppo.PPOConfig(policy_hidden=[32]))


def test_ppo_learns_point_mass_far_beyond_random():
  env = PointMass(episode_length=32)
  cfg = ppo.PPOConfig(num_envs=64, unroll_length=32, num_minibatches=4, update_epochs=4,
                      learning_rate=1e-3, policy_hidden=(32, 32), value_hidden=(64, 64))
  evaluate = ppo.make_evaluate(env, num_envs=256, max_steps=32)
  uniform = ppo.make_evaluate(env, lambda p, obs, k: jax.random.uniform(k, obs.shape[:1] + (2,), jnp.float32, -1, 1),
                              num_envs=256, max_steps=32)
  random_return = float(uniform(None, jax.random.key(7)))
  init_return = float(evaluate(ppo.init(env, cfg, jax.random.key(0)), jax.random.key(7)))
  stops = []  # the callback stops training after 30 of the 100 iterations
  state, hist = ppo.train(env, cfg, iterations=100, key=jax.random.key(0), progress=False,
                          callback=lambda i, m: stops.append(i) or i == 30)
  assert stops == list(range(1, 31)) and len(hist) == 30 and int(state.iteration) == 30
  assert hist[-1]["env_steps"] == 30 * 64 * 32 and math.isfinite(hist[-1]["loss"])
  trained = float(evaluate(state, jax.random.key(7)))
  greedy = float(ppo.make_evaluate(env, lambda p, o, k: ppo.act(p, o, deterministic=True),
                                   num_envs=256, max_steps=32)(state, jax.random.key(7)))
  print(f"uniform {random_return:.1f} initial {init_return:.1f} trained {trained:.1f} greedy {greedy:.1f}")
  # returns are minus the summed distance: training must cut it to under a third of random's
  assert random_return < -20 and init_return < -20
  assert trained > random_return / 3 and greedy > random_return / 3
  assert hist[-1]["episode_return"] > hist[0]["episode_return"] / 3
  assert sum(h["terminal_sum/success"] for h in hist[-5:]) > 5 * 64 * 0.3  # reached in >30% of episodes
  a = ppo.act(state, jnp.zeros((3, 6), jnp.float32), jax.random.key(1))
  assert a.shape == (3, 2) and float(jnp.max(jnp.abs(a))) <= 1.0
  with pytest.raises(TrojaxError, match="key is required"):
    ppo.act(state, jnp.zeros((6,), jnp.float32))


def test_on_lowered_runs_once_before_the_first_iteration_and_changes_nothing():
  """ppo.train(on_lowered=...) compiles the lowered iteration itself: the same states and metrics
  as the plain jitted path, iteration after iteration (a type change in the state between
  iterations would make the compiled program refuse the second call)."""
  env = PointMass(episode_length=20)
  events = []
  plain, hist_a = ppo.train(env, SMALL, iterations=3, key=jax.random.key(5), progress=False)
  gated, hist_b = ppo.train(env, SMALL, iterations=3, key=jax.random.key(5), progress=False,
                            on_lowered=lambda: events.append("lowered"),
                            callback=lambda i, m: events.append(i) and False)
  assert events == ["lowered", 1, 2, 3]
  for a, b in zip(jax.tree.leaves(plain.params), jax.tree.leaves(gated.params)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  for ma, mb in zip(hist_a, hist_b):
    assert ma["loss"] == mb["loss"] and ma["reward_mean"] == mb["reward_mean"]
