"""A 2-D point mass that must reach a target: a tiny brax `Env` for testing and benchmarking PPO.

Pure jnp (no MJX), so a PPO run on it costs seconds and isolates the learner from the physics.
The point starts and the target lies uniformly in [-1, 1]^2; the action (2,) in [-1, 1] is an
acceleration of `accel` m/s^2; velocity decays by `damping` per step of `dt` s. Reward per step:
minus the distance to the target. Episodes last exactly `episode_length` steps and end with
done = 1 (a termination, like the grasping environment's fixed-length episodes).

All of the state lives in `pipeline_state` (a dict), so brax's AutoResetWrapper, which restores
only `pipeline_state` and `obs`, resets it correctly. Metrics, at every step: `distance`,
`success` (distance < `success_radius`) and `success_by_quadrant`, the success one-hot over the
target's quadrant (4,): a fixed-shape vector like the grasping env's `success_by_object` (off with
`by_quadrant=False`: brax's EpisodeWrapper accumulates scalar metrics only).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

import trojax.sim.mjx_import  # noqa: F401  (before brax, which imports mjx: quietly, once)
from brax.envs.base import Env, State


class PointMass(Env):
  """Reach a random target with a damped 2-D point mass; fixed-length episodes."""

  def __init__(self, episode_length: int = 32, dt: float = 0.1, accel: float = 4.0,
               damping: float = 0.9, success_radius: float = 0.1, by_quadrant: bool = True):
    self.episode_length = int(episode_length)
    self.dt, self.accel, self.damping = float(dt), float(accel), float(damping)
    self.success_radius = float(success_radius)
    self.by_quadrant = bool(by_quadrant)  # False for brax's trainer: its EpisodeWrapper takes scalars only

  @property
  def observation_size(self) -> int:
    return 6  # position, velocity, target - position

  @property
  def action_size(self) -> int:
    return 2

  @property
  def backend(self) -> str:
    return "toy"

  def reset(self, rng: jax.Array) -> State:
    k_pos, k_target = jax.random.split(rng)
    ps = {"pos": jax.random.uniform(k_pos, (2,), jnp.float32, -1.0, 1.0),
          "vel": jnp.zeros((2,), jnp.float32),
          "target": jax.random.uniform(k_target, (2,), jnp.float32, -1.0, 1.0),
          "t": jnp.zeros((), jnp.int32)}
    zero = jnp.zeros((), jnp.float32)
    return State(pipeline_state=ps, obs=self._obs(ps), reward=zero, done=zero,
                 metrics=self._metrics(ps))

  def step(self, state: State, action: jax.Array) -> State:
    ps = state.pipeline_state
    a = jnp.clip(action.astype(jnp.float32), -1.0, 1.0)
    vel = self.damping * ps["vel"] + (self.dt * self.accel) * a
    pos = ps["pos"] + self.dt * vel
    ps = {"pos": pos, "vel": vel, "target": ps["target"], "t": ps["t"] + 1}
    metrics = self._metrics(ps)
    done = (ps["t"] >= self.episode_length).astype(jnp.float32)
    return state.replace(pipeline_state=ps, obs=self._obs(ps), reward=-metrics["distance"],
                         done=done, metrics=metrics)

  def _obs(self, ps) -> jax.Array:
    return jnp.concatenate([ps["pos"], ps["vel"], ps["target"] - ps["pos"]])

  def _metrics(self, ps) -> dict:
    distance = jnp.linalg.norm(ps["target"] - ps["pos"])
    success = (distance < self.success_radius).astype(jnp.float32)
    quadrant = (ps["target"][0] >= 0).astype(jnp.int32) + 2 * (ps["target"][1] >= 0).astype(jnp.int32)
    metrics = {"distance": distance, "success": success}
    if self.by_quadrant:
      metrics["success_by_quadrant"] = success * jax.nn.one_hot(quadrant, 4, dtype=jnp.float32)
    return metrics
