"""Minimal layers as (init, apply) pairs over nested dicts of arrays (no flax).

Parameters are float32 whatever `jax_enable_x64` says; `apply` functions take a compute dtype
(bfloat16 on the GPU) for matmul inputs and outputs, while layer norms and softmaxes run in float32
(mixed precision as in the training recipe, supplementary C). Biases are added with explicit
broadcasting, since trojax's tests run with `jax_numpy_rank_promotion="raise"`.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

PARAM_DTYPE = jnp.float32


def dense_init(key, d_in: int, d_out: int, *, bias: bool = True, zero: bool = False,
               scale: float = 1.0) -> dict:
  """LeCun-normal weights (truncated at 2 std), zero bias; `zero` for adaLN-zero style gates."""
  if zero:
    w = jnp.zeros((d_in, d_out), PARAM_DTYPE)
  else:
    std = scale / math.sqrt(d_in) / 0.87962566  # the truncation shrinks the std by this factor
    w = std * jax.random.truncated_normal(key, -2.0, 2.0, (d_in, d_out), PARAM_DTYPE)
  return {"w": w, "b": jnp.zeros((d_out,), PARAM_DTYPE)} if bias else {"w": w}


def lead(b, ndim: int):
  """(D,) -> (1,...,1,D) with `ndim` axes, so it broadcasts without rank promotion."""
  return b.reshape((1,) * (ndim - b.ndim) + b.shape)


def dense(p: dict, x, dtype=jnp.float32):
  """(..., d_in) -> (..., d_out) in `dtype`."""
  y = jnp.einsum("...i,io->...o", x.astype(dtype), p["w"].astype(dtype))
  if "b" in p:
    y = y + lead(p["b"].astype(dtype), y.ndim)
  return y


def mlp_init(key, dims: tuple[int, ...], *, zero_last: bool = False) -> list:
  keys = jax.random.split(key, len(dims) - 1)
  return [dense_init(k, a, b, zero=zero_last and i == len(dims) - 2)
          for i, (k, a, b) in enumerate(zip(keys, dims[:-1], dims[1:]))]


def mlp(p: list, x, dtype=jnp.float32, *, final_activation: bool = False):
  """SiLU between layers (and after the last when asked)."""
  for i, layer in enumerate(p):
    x = dense(layer, x, dtype)
    if i < len(p) - 1 or final_activation:
      x = jax.nn.silu(x)
  return x


def layer_norm(x, eps: float = 1e-6):
  """Affine-free layer norm in float32 over the last axis (adaLN supplies scale and shift)."""
  x = x.astype(jnp.float32)
  mu = jnp.mean(x, axis=-1, keepdims=True)
  var = jnp.mean(jnp.square(x - mu), axis=-1, keepdims=True)
  return (x - mu) * jax.lax.rsqrt(var + eps)


def count(tree) -> int:
  """Number of scalars in a pytree of arrays (or ShapeDtypeStructs)."""
  return int(sum(math.prod(x.shape) for x in jax.tree_util.tree_leaves(tree)))
