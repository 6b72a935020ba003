"""PPO return curves: trojax.data.ppo against brax 0.14's own trainer on the toy point mass.

  python experiments/bench_ppo.py [--seeds 3] [--iterations 60] [--num-envs 128] [--points 6]

Same env (trojax.data.ppo_toy.PointMass, 32-step episodes), same hyper-parameters (swish MLPs
32x32 policy / 64x64 value, tanh-Gaussian, observation normalisation, lr, discount, GAE lambda,
clip 0.3, entropy 1e-3, value loss 0.5 * 0.5 * MSE, grad-norm clip 1, Adam) and the same env-step
budget: brax's batch_size * num_minibatches = num_envs, so one brax training step is one unroll of
every env, like one trojax iteration, with the same minibatch size and count. Both policies are
scored by one evaluator (`ppo.make_evaluate`: stochastic policy, 256 fresh episodes, the same
keys) at `points` evenly spaced fractions of the budget; the table gives the median over seeds.
Wall time is training only (evaluations excluded), compile included. brax's trainer needs
jax < 0.10 (the CPU venv); on newer jax only trojax runs, with a printed note.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import benchlib  # noqa: E402

from trojax.data import ppo  # noqa: E402
from trojax.data.ppo_toy import PointMass  # noqa: E402

EPISODE = 32


def config(num_envs: int) -> ppo.PPOConfig:
  return ppo.PPOConfig(num_envs=num_envs, unroll_length=16, num_minibatches=4, update_epochs=4,
                       learning_rate=1e-3, discount=0.97, gae_lambda=0.95, clip_epsilon=0.3,
                       value_coef=0.5, entropy_coef=1e-3, max_grad_norm=1.0,
                       policy_hidden=(32, 32), value_hidden=(64, 64), normalize_observations=True,
                       reward_scaling=1.0)


def eval_keys(points: int):
  return [jax.random.key(1000 + k) for k in range(points)]


def run_trojax(env, cfg, seed: int, iterations: int, points: int):
  evaluate = ppo.make_evaluate(env, num_envs=256, max_steps=EPISODE)
  marks = {round(iterations * k / (points - 1)): k for k in range(points)}
  step_fn = ppo.make_iteration(env, cfg)
  state = ppo.init(env, cfg, jax.random.key(seed))
  curve, train_s = [float(evaluate(state, eval_keys(points)[0]))], 0.0
  for i in range(1, iterations + 1):
    t0 = time.perf_counter()
    state, m = step_fn(state)
    jax.block_until_ready(m)
    train_s += time.perf_counter() - t0
    if i in marks:
      curve.append(float(evaluate(state, eval_keys(points)[marks[i]])))
  return curve, train_s


def run_brax(env, cfg, seed: int, iterations: int, points: int):
  from brax.training.agents.ppo import networks as ppo_networks
  from brax.training.agents.ppo import train as brax_ppo
  curve, eval_s, evaluator = [], [0.0], {}

  def on_params(step, make_policy, params):
    t0 = time.perf_counter()
    if "fn" not in evaluator:
      evaluator["fn"] = ppo.make_evaluate(env, lambda p, obs, k: make_policy(p)(obs, k)[0],
                                          num_envs=256, max_steps=EPISODE)
    curve.append(float(evaluator["fn"](params, eval_keys(points)[len(curve)])))
    eval_s[0] += time.perf_counter() - t0

  factory = functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=cfg.policy_hidden,
                              value_hidden_layer_sizes=cfg.value_hidden)
  t0 = time.perf_counter()
  brax_ppo.train(env, num_timesteps=iterations * cfg.num_envs * cfg.unroll_length, episode_length=EPISODE,
                 num_envs=cfg.num_envs, batch_size=cfg.num_envs // cfg.num_minibatches,
                 num_minibatches=cfg.num_minibatches, unroll_length=cfg.unroll_length,
                 num_updates_per_batch=cfg.update_epochs, learning_rate=cfg.learning_rate,
                 discounting=cfg.discount, gae_lambda=cfg.gae_lambda, clipping_epsilon=cfg.clip_epsilon,
                 entropy_cost=cfg.entropy_coef, vf_loss_coefficient=cfg.value_coef,
                 max_grad_norm=cfg.max_grad_norm, normalize_observations=cfg.normalize_observations,
                 reward_scaling=cfg.reward_scaling, network_factory=factory, seed=seed,
                 num_evals=points, run_evals=False, policy_params_fn=on_params)
  return curve, time.perf_counter() - t0 - eval_s[0]


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__)
  p.add_argument("--seeds", type=int, default=3)
  p.add_argument("--iterations", type=int, default=60, help="trojax iterations = brax training steps")
  p.add_argument("--num-envs", type=int, default=128)
  p.add_argument("--points", type=int, default=6, help="evaluations, evenly spaced, 0 and the budget included")
  args = p.parse_args(argv)
  if args.iterations % (args.points - 1):
    p.error("--iterations must be a multiple of --points - 1 (brax evaluates after equal epochs)")
  cfg = config(args.num_envs)
  budget = args.iterations * cfg.num_envs * cfg.unroll_length
  runs = {"trojax": run_trojax}
  if tuple(int(x) for x in jax.__version__.split(".")[:2]) < (0, 10):
    runs["brax 0.14 ppo.train"] = run_brax
  else:
    print(f"note: brax's PPO trainer needs jax < 0.10 (this is jax {jax.__version__}); running trojax only")
  rows = []
  for name, fn in runs.items():
    env = PointMass(episode_length=EPISODE, by_quadrant=False)
    curves, walls = [], []
    for seed in range(args.seeds):
      curve, wall = fn(env, cfg, seed, args.iterations, args.points)
      curves.append(curve)
      walls.append(wall)
      print(name, seed, [round(c, 2) for c in curve], f"{wall:.1f} s", flush=True)
    med = np.median(np.asarray(curves), axis=0)
    rows.append([name, *[float(x) for x in med], float(np.median(walls)), budget / float(np.median(walls))])
  fracs = [f"{k / (args.points - 1):.1f}" for k in range(args.points)]
  text = benchlib.table(["trainer", *[f"return @{f}" for f in fracs], "train s", "env-steps/s"], rows)
  benchlib.record(f"PPO on the toy point mass, trojax vs brax ({benchlib.device_name()})", text + (
      f"\n\nMedian over {args.seeds} seeds of the mean return of 256 fresh episodes (stochastic policy, same "
      f"evaluator and keys for both) at fractions of a {budget:,}-step budget ({cfg.num_envs} envs x "
      f"{cfg.unroll_length} steps x {args.iterations} updates of {cfg.update_epochs} epochs x "
      f"{cfg.num_minibatches} minibatches). Return = minus the summed distance to the target over 32 steps. "
      "Train s: training only, compile included, evaluations excluded."))


if __name__ == "__main__":
  main()
