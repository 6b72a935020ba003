"""The one exception type trojax raises for bad input."""


class TrojaxError(ValueError):
  """Bad input: the message names the file or argument and what is wrong with it."""
