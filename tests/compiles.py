"""Timing jax's compile work: `with compile_events() as ev: ...` lists (event, seconds) for every
trace, lowering and XLA compile jax records inside the block (jax.monitoring events), so a test can
assert that a call ran a program compiled before it. `compile_seconds(ev)` is the longest one:
eager jnp calls trace and compile tiny programs of their own (under 0.1 s each, but their sum
reached 0.65 s on a loaded 2-core CI machine), while an MJX program's trace alone takes seconds
(and the persistent cache would hide a backend compile, not the trace and lowering in front of it)."""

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
  """The longest single trace, lowering or compile among events (0 when there is none)."""
  return float(max((secs for _, secs in events), default=0.0))
