"""PPO (Schulman et al. 2017) in pure JAX on brax's `Env` API, one jitted program per iteration.

  state, history = ppo.train(env, ppo.PPOConfig(num_envs=1024), iterations=500, key=key)
  action = ppo.act(state, obs, deterministic=True)

Why here: the grasp-data pipeline trains policies on an MJX grasping env and needs a hook for
rewards computed from the whole rollout (e.g. a diversity bonus from a memory bank), which brax's
trainer (flax, optax, pmap) has no place for. So this is a small PPO with parameters as dicts of
arrays and the optimiser from `trojax.optim`, following brax's choices where they matter:
- policy: swish MLP -> 2A numbers (mean, pre-softplus scale), std = softplus + 0.001, actions
  tanh(Gaussian) (brax's NormalTanhDistribution: log-prob with the tanh Jacobian, entropy as the
  Gaussian's plus a one-sample estimate of E log|d tanh|); value: swish MLP; lecun-uniform init.
- observations normalised by running mean/variance (merged per rollout), clipped to +-5 sigma
  (brax does not clip; the clip only bounds outliers a fresh normaliser has not seen).
- value loss 0.5 * value_coef * mean((V - target)^2), brax's scaling (value_coef 0.5 = brax).
Differences from brax: GAE is the standard one, computed once per rollout (brax recomputes it per
minibatch with the current value net, and its advantage uses the lambda-return of the next step);
minibatches are shuffled over transitions, not whole unrolls; envs reset with a fresh key per
episode (brax's AutoResetWrapper replays each env's first state); truncation bootstraps from the
value of the true final observation (brax drops the truncated transition).
Against brax 0.14's ppo.train with matched settings and budget (experiments/bench_ppo.py, toy
PointMass, CPU, median of 3 seeds) the return curves agree within seed noise (-17.2 vs -15.2 at
20% of 123k steps, -6.9 vs -6.9 at the end, from about -51), at 2.4x brax's env-steps/s.

Rollout: `unroll_length` steps of `num_envs` vmapped envs; an env whose `state.done` is 1 is
reset with a fresh key (`jnp.where` over the state pytree, under a `lax.cond` so steps without
any finished episode skip the reset). `done` is a termination (no bootstrap) unless
`state.info["truncation"]` is 1, brax's time-limit flag, when it bootstraps.
`reward_hook(hook_state, transitions) -> (hook_state, extra_reward (T, num_envs))` runs after the
rollout and before GAE; the extra reward is added to the env reward (then both are scaled by
`reward_scaling`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from trojax import optim
from trojax.errors import TrojaxError

MIN_STD = 1e-3  # brax's NormalTanhDistribution floor on the policy std


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  num_envs: int = 256  # parallel envs, vmapped
  unroll_length: int = 16  # env steps per env per iteration: a batch is num_envs * unroll_length
  num_minibatches: int = 8  # must divide num_envs * unroll_length
  update_epochs: int = 4  # passes over the batch per iteration, each freshly shuffled
  learning_rate: float = 3e-4  # AdamW, constant, no weight decay (plain Adam as in brax)
  discount: float = 0.97
  gae_lambda: float = 0.95
  clip_epsilon: float = 0.3  # ratio clip (brax's default)
  value_coef: float = 0.5  # value loss = 0.5 * value_coef * mean((V - target)^2)
  entropy_coef: float = 1e-3  # bonus on the (estimated) tanh-Gaussian entropy
  max_grad_norm: float | None = 1.0  # global gradient norm clip; None disables
  policy_hidden: tuple[int, ...] = (64, 64)  # swish MLP hidden sizes
  value_hidden: tuple[int, ...] = (128, 128)
  normalize_observations: bool = True  # running mean/std of observations, per rollout
  obs_clip: float = 5.0  # normalised observations are clipped to +-obs_clip sigma
  reward_scaling: float = 1.0  # multiplies (env + extra) rewards before GAE


class Normalizer(NamedTuple):
  """Running observation statistics: count, mean and M2 (sum of squared deviations)."""

  count: jax.Array  # () float32
  mean: jax.Array  # (obs,) float32
  m2: jax.Array  # (obs,) float32
  clip: jax.Array  # () float32: +-clip after normalising; inf when normalisation is off


class Transition(NamedTuple):
  """One rollout, every field with leading axes (T, num_envs)."""

  obs: jax.Array  # observation the action was taken in
  action: jax.Array  # tanh-squashed action sent to env.step, in [-1, 1]
  raw_action: jax.Array  # the Gaussian sample before tanh
  log_prob: jax.Array  # behaviour log-prob of `action` (tanh-corrected)
  reward: jax.Array  # env reward of the step
  done: jax.Array  # 1.0 where the episode ended at this step
  truncation: jax.Array  # 1.0 where it ended by a time limit (bootstrapped); zeros without one
  next_obs: jax.Array  # observation after the step, before any auto-reset
  info: Any  # the env's state.info after the step (before reset)
  metrics: Any  # the env's state.metrics after the step (before reset)


class Batch(NamedTuple):
  """What the update consumes, (T, num_envs) leading axes; advantages not yet normalised."""

  obs: jax.Array
  raw_action: jax.Array
  log_prob: jax.Array
  advantages: jax.Array
  targets: jax.Array  # value targets: advantages + values
  values: jax.Array
  reward: jax.Array  # env + extra reward, unscaled


class PPOState(NamedTuple):
  params: dict  # {"policy": MLP, "value": MLP}, MLP = {"layer0": {"w", "b"}, ...}
  opt_state: optim.AdamWState
  normalizer: Normalizer
  env_state: Any  # brax State with a leading num_envs axis
  episode_return: jax.Array  # (num_envs,) env reward summed over each running episode
  key: jax.Array
  iteration: jax.Array  # () int32, iterations done
  hook: Any = None  # the reward hook's state (give init the structure the hook returns, or the
  # first iteration's output differs from its input and the jitted iteration compiles twice)


# --- networks ---------------------------------------------------------------------------------

def mlp_init(key, sizes) -> dict:
  """Dense layers sizes[0] -> ... -> sizes[-1], lecun-uniform weights and zero biases (as brax)."""
  keys = jax.random.split(key, len(sizes) - 1)
  layers = {}
  for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:])):
    lim = math.sqrt(3.0 / n_in)
    layers[f"layer{i}"] = {"w": jax.random.uniform(k, (n_in, n_out), jnp.float32, -lim, lim),
                           "b": jnp.zeros((n_out,), jnp.float32)}
  return layers


def mlp_apply(layers: dict, x):
  """x (..., in) -> (..., out); swish between layers, none after the last."""
  n = len(layers)
  for i in range(n):
    w, b = layers[f"layer{i}"]["w"], layers[f"layer{i}"]["b"]
    x = x @ w + _lead(b, x)
    if i < n - 1:
      x = jax.nn.silu(x)
  return x


def _lead(v, x):
  """v reshaped to broadcast against x's trailing axes (no implicit rank promotion)."""
  return jnp.reshape(v, (1,) * (x.ndim - v.ndim) + v.shape)


def policy_dist(policy_params, nobs):
  """Normalised observations (..., obs) -> (loc, scale) of the pre-tanh Gaussian, (..., A) each."""
  loc, s = jnp.split(mlp_apply(policy_params, nobs), 2, axis=-1)
  return loc, jax.nn.softplus(s) + MIN_STD


def value_apply(value_params, nobs):
  return mlp_apply(value_params, nobs)[..., 0]


def _tanh_log_det(x):
  """log |d tanh(x)/dx| = log(1 - tanh(x)^2), in the form that stays finite for large |x|."""
  return 2.0 * (math.log(2.0) - x - jax.nn.softplus(-2.0 * x))


def tanh_normal_log_prob(loc, scale, raw_action):
  """log-density of tanh(raw_action) under tanh(N(loc, scale)), summed over the last axis."""
  z = (raw_action - loc) / scale
  log_normal = -0.5 * jnp.square(z) - jnp.log(scale) - 0.5 * math.log(2.0 * math.pi)
  return jnp.sum(log_normal - _tanh_log_det(raw_action), axis=-1)


def tanh_normal_entropy(loc, scale, key):
  """Entropy of tanh(N(loc, scale)) as brax estimates it: Gaussian entropy + log|d tanh| at one
  reparameterised sample (the transform's entropy has no closed form)."""
  x = loc + scale * jax.random.normal(key, loc.shape, loc.dtype)
  gaussian = 0.5 + 0.5 * math.log(2.0 * math.pi) + jnp.log(scale)
  return jnp.sum(gaussian + _tanh_log_det(x), axis=-1)


def clipped_surrogate(ratio, advantages, clip_epsilon: float):
  """Per-sample PPO objective (to maximise): min(r A, clip(r, 1 - eps, 1 + eps) A)."""
  clipped = jnp.clip(ratio, 1.0 - clip_epsilon, 1.0 + clip_epsilon)
  return jnp.minimum(ratio * advantages, clipped * advantages)


# --- observation normaliser -------------------------------------------------------------------

def normalizer_init(size: int, clip: float = 5.0) -> Normalizer:
  zeros = jnp.zeros((size,), jnp.float32)
  return Normalizer(jnp.zeros((), jnp.float32), zeros, zeros, jnp.asarray(clip, jnp.float32))


def normalizer_update(norm: Normalizer, batch) -> Normalizer:
  """Merges the statistics of batch (..., obs) into norm (Chan et al.'s pairwise Welford)."""
  x = jnp.reshape(batch, (-1, norm.mean.shape[0])).astype(jnp.float32)
  n = jnp.asarray(x.shape[0], jnp.float32)
  b_mean = jnp.mean(x, axis=0)
  b_m2 = jnp.sum(jnp.square(x - b_mean[None]), axis=0)
  count = norm.count + n
  delta = b_mean - norm.mean
  mean = norm.mean + delta * (n / count)
  m2 = norm.m2 + b_m2 + jnp.square(delta) * (norm.count * n / count)
  return norm._replace(count=count, mean=mean, m2=m2)


def normalizer_std(norm: Normalizer):
  """Population std (1 before any data), floored at 1e-6 so constant features stay finite."""
  var = jnp.where(norm.count > 0, norm.m2 / jnp.maximum(norm.count, 1.0), 1.0)
  return jnp.clip(jnp.sqrt(jnp.maximum(var, 0.0)), 1e-6, 1e6)


def normalize(norm: Normalizer, obs):
  x = (obs.astype(jnp.float32) - _lead(norm.mean, obs)) / _lead(normalizer_std(norm), obs)
  return jnp.clip(x, -norm.clip, norm.clip)


# --- GAE --------------------------------------------------------------------------------------

def gae(rewards, values, next_values, termination, done, *, discount: float, gae_lambda: float):
  """Generalised advantage estimation over (T, B) arrays -> (advantages, value targets).

  delta_t = r_t + discount (1 - termination_t) V(next_obs_t) - V(obs_t);
  A_t = delta_t + discount gae_lambda (1 - done_t) A_{t+1}, with A_T = 0 (the unroll's end
  bootstraps through V(next_obs)). Truncation is done without termination: it bootstraps but
  stops the accumulation across the reset."""
  deltas = rewards + discount * (1.0 - termination) * next_values - values

  def back(acc, x):
    delta, d = x
    acc = delta + discount * gae_lambda * (1.0 - d) * acc
    return acc, acc

  _, adv = jax.lax.scan(back, jnp.zeros_like(values[0]), (deltas, done), reverse=True)
  return adv, adv + values


# --- init, rollout, update --------------------------------------------------------------------

def _check_config(cfg: PPOConfig) -> None:
  for name in ("num_envs", "unroll_length", "num_minibatches", "update_epochs"):
    v = getattr(cfg, name)
    if not isinstance(v, int) or v < 1:
      raise TrojaxError(f"PPOConfig.{name}={v!r}: must be a positive int")
  batch = cfg.num_envs * cfg.unroll_length
  if batch % cfg.num_minibatches:
    raise TrojaxError(f"PPOConfig.num_minibatches={cfg.num_minibatches}: must divide num_envs * "
                      f"unroll_length = {batch}")
  if not 0.0 < cfg.discount <= 1.0 or not 0.0 <= cfg.gae_lambda <= 1.0:
    raise TrojaxError(f"PPOConfig.discount={cfg.discount} / gae_lambda={cfg.gae_lambda}: need "
                      "0 < discount <= 1 and 0 <= gae_lambda <= 1")
  for name in ("learning_rate", "clip_epsilon", "obs_clip"):
    if not getattr(cfg, name) > 0:
      raise TrojaxError(f"PPOConfig.{name}={getattr(cfg, name)}: must be > 0")
  if cfg.max_grad_norm is not None and not cfg.max_grad_norm > 0:
    raise TrojaxError(f"PPOConfig.max_grad_norm={cfg.max_grad_norm}: must be > 0 or None")
  for name in ("policy_hidden", "value_hidden"):
    h = getattr(cfg, name)
    if not isinstance(h, tuple) or not all(isinstance(n, int) and n > 0 for n in h):
      raise TrojaxError(f"PPOConfig.{name}={h!r}: must be a tuple of positive ints")


def _check_env(env, key):
  """Validates sizes and that step() keeps reset()'s pytree -> the stepped state's ShapeDtypeStructs."""
  for name in ("observation_size", "action_size"):
    v = getattr(env, name, None)
    if not isinstance(v, int) or v < 1:
      raise TrojaxError(f"env.{name}={v!r}: must be a positive int (a flat vector env)")
  reset = jax.eval_shape(env.reset, key)
  if reset.obs.shape != (env.observation_size,):
    raise TrojaxError(f"env: reset() gives obs of shape {reset.obs.shape}, expected "
                      f"({env.observation_size},) from env.observation_size")
  step = jax.eval_shape(env.step, reset, jax.ShapeDtypeStruct((env.action_size,), jnp.float32))
  shapes = lambda t: jax.tree.map(lambda x: x.shape, t)
  if shapes(step) != shapes(reset):
    # the auto-reset selects leaf by leaf between a stepped and a fresh state
    raise TrojaxError("env: step() returns a state whose pytree (keys or shapes) differs from "
                      f"reset()'s:\n reset: {shapes(reset)}\n step:  {shapes(step)}")
  return step


def _cast_like(tree, like):
  """tree's leaves in like's dtypes: reset and step may disagree (brax's EpisodeWrapper under x64
  does), and a scan carry must keep one type."""
  return jax.tree.map(lambda x, s: jnp.asarray(x, s.dtype), tree, like)


def _strip_weak(tree):
  """Drops weak types, so a scan carry keeps exactly the types it started with."""
  return jax.tree.map(lambda x: jnp.asarray(x, jnp.asarray(x).dtype), tree)


def init(env, cfg: PPOConfig, key, hook=None) -> PPOState:
  """Fresh networks, optimiser, normaliser and num_envs reset envs; `hook` seeds the hook state."""
  _check_config(cfg)
  k_pol, k_val, k_env, k_next = jax.random.split(key, 4)
  spec = _check_env(env, k_env)
  obs, act = env.observation_size, env.action_size
  params = {"policy": mlp_init(k_pol, (obs, *cfg.policy_hidden, 2 * act)),
            "value": mlp_init(k_val, (obs, *cfg.value_hidden, 1))}
  env_state = _cast_like(jax.jit(jax.vmap(env.reset))(jax.random.split(k_env, cfg.num_envs)), spec)
  clip = cfg.obs_clip if cfg.normalize_observations else math.inf
  return PPOState(params=params, opt_state=optim.init(params), normalizer=normalizer_init(obs, clip),
                  env_state=env_state, episode_return=jnp.zeros((cfg.num_envs,), jnp.float32),
                  key=k_next, iteration=jnp.zeros((), jnp.int32), hook=hook)


def _auto_reset(env, state, done, key):
  """Envs with done = 1 replaced by env.reset(fresh key); skipped when no episode ended."""
  def reset(_):
    fresh = jax.vmap(env.reset)(jax.random.split(key, done.shape[0]))
    pick = lambda a, b: jnp.where(jnp.reshape(done > 0, done.shape + (1,) * (a.ndim - 1)),
                                  a.astype(b.dtype), b)
    return _strip_weak(jax.tree.map(pick, fresh, state))

  return jax.lax.cond(jnp.any(done > 0), reset, lambda _: _strip_weak(state), None)


def _rollout(env, cfg: PPOConfig, params, norm, env_state, key):
  def step(s, k):
    k_act, k_reset = jax.random.split(k)
    obs = s.obs.astype(jnp.float32)
    loc, scale = policy_dist(params["policy"], normalize(norm, obs))
    raw = loc + scale * jax.random.normal(k_act, loc.shape, jnp.float32)
    action = jnp.tanh(raw)
    nxt = jax.vmap(env.step)(s, action)
    done = nxt.done.astype(jnp.float32)
    trunc = nxt.info["truncation"].astype(jnp.float32) if "truncation" in nxt.info else jnp.zeros_like(done)
    tr = Transition(obs=obs, action=action, raw_action=raw,
                    log_prob=tanh_normal_log_prob(loc, scale, raw), reward=nxt.reward.astype(jnp.float32),
                    done=done, truncation=trunc, next_obs=nxt.obs.astype(jnp.float32), info=nxt.info,
                    metrics=nxt.metrics)
    return _auto_reset(env, nxt, done, k_reset), tr

  return jax.lax.scan(step, env_state, jax.random.split(key, cfg.unroll_length))


def _episode_returns(start, rewards, done):
  """-> (returns carried past the unroll (B,), running episode returns (T, B) incl. each step)."""
  def f(ret, x):
    r, d = x
    ret = ret + r
    return ret * (1.0 - d), ret

  return jax.lax.scan(f, start, (rewards, done))


def _rollout_metrics(tr: Transition, extra, returns) -> dict:
  done = tr.done
  finished = jnp.sum(done)
  m = {"reward_mean": jnp.mean(tr.reward), "extra_reward_mean": jnp.mean(extra),
       "episodes": finished,
       # NaN when no episode ended this iteration (0 would read as a real return)
       "episode_return": jnp.where(finished > 0, jnp.sum(done * returns) / jnp.maximum(finished, 1.0),
                                   jnp.nan)}
  for name, v in tr.metrics.items():
    v = jnp.asarray(v, jnp.float32)
    w = jnp.reshape(done, done.shape + (1,) * (v.ndim - 2))
    m[f"terminal_sum/{name}"] = jnp.sum(w * v, axis=(0, 1))
  return m


def _collect(env, cfg: PPOConfig, reward_hook, state: PPOState, key):
  """Rollout, hook, normaliser update and GAE -> (state, Batch, metrics); state.key untouched."""
  env_state, tr = _rollout(env, cfg, state.params, state.normalizer, state.env_state, key)
  hook, extra = state.hook, jnp.zeros_like(tr.reward)
  if reward_hook is not None:
    hook, extra = reward_hook(state.hook, tr)
    if jnp.shape(extra) != tr.reward.shape:
      raise TrojaxError(f"reward_hook: extra_reward has shape {jnp.shape(extra)}, expected "
                        f"(unroll_length, num_envs) = {tr.reward.shape}")
    extra = jnp.asarray(extra, jnp.float32)
  norm = normalizer_update(state.normalizer, tr.obs) if cfg.normalize_observations else state.normalizer
  # values under the updated statistics, which the minibatch updates also use (brax's order)
  values = value_apply(state.params["value"], normalize(norm, tr.obs))
  next_values = value_apply(state.params["value"], normalize(norm, tr.next_obs))
  reward = tr.reward + extra
  adv, targets = gae(cfg.reward_scaling * reward, values, next_values, tr.done * (1.0 - tr.truncation),
                     tr.done, discount=cfg.discount, gae_lambda=cfg.gae_lambda)
  ep_ret, returns = _episode_returns(state.episode_return, tr.reward, tr.done)
  batch = Batch(tr.obs, tr.raw_action, tr.log_prob, adv, targets, values, reward)
  state = state._replace(normalizer=norm, env_state=env_state, episode_return=ep_ret, hook=hook)
  return state, batch, _rollout_metrics(tr, extra, returns)


def ppo_loss(params, cfg: PPOConfig, norm: Normalizer, mb: Batch, key):
  """Clipped surrogate + value loss - entropy bonus on one minibatch -> (loss, metrics)."""
  nobs = normalize(norm, mb.obs)
  loc, scale = policy_dist(params["policy"], nobs)
  log_ratio = tanh_normal_log_prob(loc, scale, mb.raw_action) - mb.log_prob
  ratio = jnp.exp(log_ratio)
  adv = (mb.advantages - jnp.mean(mb.advantages)) / (jnp.std(mb.advantages) + 1e-8)
  policy_loss = -jnp.mean(clipped_surrogate(ratio, adv, cfg.clip_epsilon))
  value_loss = 0.5 * cfg.value_coef * jnp.mean(jnp.square(value_apply(params["value"], nobs) - mb.targets))
  entropy = jnp.mean(tanh_normal_entropy(loc, scale, key))
  loss = policy_loss + value_loss - cfg.entropy_coef * entropy
  return loss, {"loss": loss, "policy_loss": policy_loss, "value_loss": value_loss,
                "entropy": entropy, "approx_kl": jnp.mean(ratio - 1.0 - log_ratio),  # k3 estimator
                "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > cfg.clip_epsilon).astype(jnp.float32)),
                "policy_std": jnp.mean(scale)}


def _adamw(cfg: PPOConfig) -> optim.AdamWConfig:
  return optim.AdamWConfig(lr=cfg.learning_rate, weight_decay=0.0, warmup_steps=0,
                           clip_norm=cfg.max_grad_norm)


def _update(cfg: PPOConfig, params, opt_state, norm, batch: Batch, key):
  """update_epochs x num_minibatches AdamW steps on shuffled transitions -> (params, opt, metrics)."""
  n = cfg.num_envs * cfg.unroll_length
  flat = jax.tree.map(lambda x: jnp.reshape(x, (n,) + x.shape[2:]), batch)
  grad_fn = jax.value_and_grad(ppo_loss, has_aux=True)
  opt_cfg = _adamw(cfg)

  def minibatch(carry, xs):
    params, opt_state = carry
    mb, k = xs
    (_, info), grads = grad_fn(params, cfg, norm, mb, k)
    params, opt_state, o = optim.update(opt_cfg, grads, opt_state, params)
    return (params, opt_state), {**info, "grad_norm": o["grad_norm"]}

  def epoch(carry, k):
    k_perm, k_mb = jax.random.split(k)
    perm = jax.random.permutation(k_perm, n)
    mbs = jax.tree.map(lambda x: jnp.reshape(x[perm], (cfg.num_minibatches, -1) + x.shape[1:]), flat)
    return jax.lax.scan(minibatch, carry, (mbs, jax.random.split(k_mb, cfg.num_minibatches)))

  (params, opt_state), infos = jax.lax.scan(epoch, (params, opt_state),
                                            jax.random.split(key, cfg.update_epochs))
  return params, opt_state, jax.tree.map(jnp.mean, infos)


def make_collect(env, cfg: PPOConfig, reward_hook: Callable | None = None):
  """Jitted collect(state) -> (state, Batch, rollout metrics): one iteration's data, no update.
  Advances state.key, env states, normaliser and hook state; for tests and diagnostics."""
  _check_config(cfg)

  def collect(state: PPOState):
    k, k_next = jax.random.split(state.key)
    state, batch, metrics = _collect(env, cfg, reward_hook, state, k)
    return state._replace(key=k_next), batch, metrics

  return jax.jit(collect)


def make_iteration(env, cfg: PPOConfig, reward_hook: Callable | None = None):
  """Jitted iteration(state) -> (state, metrics): rollout, hook, GAE and the PPO update, on device.

  Metrics (device scalars unless noted): reward_mean (env reward per step), extra_reward_mean,
  episodes (finished this iteration), episode_return (mean env return of those; NaN if none),
  terminal_sum/<k> for every key of state.metrics (summed over the finished episodes' last steps,
  same shape as the metric), loss, policy_loss, value_loss, entropy, approx_kl, clip_fraction,
  policy_std, grad_norm (means over the minibatch steps), iteration (count after this one)."""
  _check_config(cfg)

  def iteration(state: PPOState):
    k_collect, k_sgd, k_next = jax.random.split(state.key, 3)
    state, batch, metrics = _collect(env, cfg, reward_hook, state, k_collect)
    params, opt_state, info = _update(cfg, state.params, state.opt_state, state.normalizer, batch, k_sgd)
    it = state.iteration + 1
    state = state._replace(params=params, opt_state=opt_state, key=k_next, iteration=it)
    return state, {**metrics, **info, "iteration": it}

  return jax.jit(iteration)


# --- training loop and acting -----------------------------------------------------------------

def _to_host(metrics) -> dict:
  host = jax.device_get(metrics)
  return {k: (float(v) if np.ndim(v) == 0 else np.asarray(v)) for k, v in host.items()}


def train(env, cfg: PPOConfig, *, iterations: int, key, reward_hook: Callable | None = None,
          hook_init=None, progress: bool = True, callback: Callable | None = None,
          on_lowered: Callable[[], None] | None = None):
  """Runs `iterations` PPO iterations -> (PPOState, history: one host-side metrics dict each).

  Each dict holds make_iteration's metrics as floats / numpy arrays plus env_steps (so far) and
  wall_s (since the start, compile included). callback(iteration, metrics), with iteration the
  1-based count, may return True to stop early. on_lowered() is called once the iteration is traced
  and lowered, before XLA compiles it: tracing holds the GIL and XLA's compile does not, so a
  thread that traces programs of its own (generate's settle warm-up) waits for it instead of
  slowing this trace down (on two cores it made the tiny preset's stage 1 25-40 s longer). The
  progress bar shows the latest finite episode return and env steps per second of the last
  iteration."""
  if not isinstance(iterations, int) or iterations < 0:
    raise TrojaxError(f"iterations={iterations!r}: must be a non-negative int")
  from tqdm.auto import tqdm

  state = init(env, cfg, key, hook=hook_init)
  step_fn = make_iteration(env, cfg, reward_hook)
  per_iter = cfg.num_envs * cfg.unroll_length
  history, last_return = [], math.nan
  t_start = time.perf_counter()
  with tqdm(total=iterations, disable=not progress, unit="it", dynamic_ncols=True) as bar:
    if on_lowered is not None:
      lowered = step_fn.lower(state)
      on_lowered()
      # The compiled program itself: the state keeps its types from one iteration to the next.
      step_fn = lowered.compile()
    for i in range(1, iterations + 1):
      t0 = time.perf_counter()
      state, m = step_fn(state)
      m = _to_host(m)
      now = time.perf_counter()
      m.update(iteration=i, env_steps=i * per_iter, wall_s=now - t_start)
      history.append(m)
      last_return = m["episode_return"] if math.isfinite(m["episode_return"]) else last_return
      bar.set_postfix(ret=f"{last_return:.3g}", sps=f"{per_iter / max(now - t0, 1e-9):,.0f}")
      bar.update(1)
      if callback is not None and callback(i, m):
        break
  return state, history


def make_evaluate(env, policy_fn: Callable | None = None, *, num_envs: int = 128, max_steps: int = 1000):
  """Jitted evaluate(policy_params, key) -> mean return of one episode per env from fresh resets.

  policy_fn(policy_params, obs (num_envs, obs), key) -> actions; by default `act` with policy_params
  a PPOState or (params, Normalizer), stochastic. Rewards after an env's first done are ignored and
  the loop stops after max_steps; the same program serves every call (params are an argument)."""
  policy_fn = policy_fn or (lambda p, obs, k: act(p, obs, k))

  def evaluate(policy_params, key):
    k_reset, k_run = jax.random.split(key)
    spec = _check_env(env, k_reset)
    s0 = _cast_like(jax.vmap(env.reset)(jax.random.split(k_reset, num_envs)), spec)

    def step(carry, k):
      s, ret, alive = carry
      s = _cast_like(env_step(s, policy_fn(policy_params, s.obs, k)), spec)
      ret = ret + alive * s.reward.astype(jnp.float32)
      return (s, ret, alive * (1.0 - s.done.astype(jnp.float32))), None

    env_step = jax.vmap(env.step)
    ones = jnp.ones((num_envs,), jnp.float32)
    (_, ret, _), _ = jax.lax.scan(step, (s0, 0.0 * ones, ones), jax.random.split(k_run, max_steps))
    return jnp.mean(ret)

  return jax.jit(evaluate)


def act(policy, obs, key=None, deterministic: bool = False):
  """Actions (..., A) in [-1, 1] for observations (..., obs): tanh(mean) when deterministic, else
  a tanh-Gaussian sample (key required). `policy` is a PPOState or (params, Normalizer)."""
  params, norm = (policy.params, policy.normalizer) if isinstance(policy, PPOState) else policy
  loc, scale = policy_dist(params["policy"], normalize(norm, jnp.asarray(obs)))
  if deterministic:
    return jnp.tanh(loc)
  if key is None:
    raise TrojaxError("act: key is required unless deterministic=True")
  return jnp.tanh(loc + scale * jax.random.normal(key, loc.shape, loc.dtype))
