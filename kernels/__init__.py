"""Pallas kernels for trojax's hot paths, each beside a plain-jnp reference that trojax falls back to."""
