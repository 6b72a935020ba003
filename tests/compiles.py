"""Timing jax's compile work: `with compile_events() as ev: ...` lists (event, seconds) for every
trace, lowering and XLA compile jax records inside the block (jax.monitoring events), so a test can
assert that a call ran a program compiled before it. `compile_seconds(ev)` sums them: eager jnp
calls trace tiny programs of their own, while an MJX program's trace alone takes seconds (and the
persistent cache would hide a backend compile, not the trace and lowering in front of it)."""

import contextlib

import jax


@contextlib.contextmanager
def compile_events():
  events: list[tuple[str, float]] = []

  def listen(name, secs, **kw):
    if name.startswith("/jax/core/compile/"):
      events.append((name, secs))

  jax.monitoring.register_event_duration_secs_listener(listen)
  try:
    yield events
  finally:
    jax.monitoring.unregister_event_duration_listener(listen)


def compile_seconds(events) -> float:
  return float(sum(secs for _, secs in events))
