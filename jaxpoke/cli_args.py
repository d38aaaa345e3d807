"""Argument parsing the `jaxpoke` subcommands share; each refuses bad input with a reason."""

from __future__ import annotations

from jaxpoke.objects import PlanarObject, load_object


def parse_floats(text: str, n: int, name: str) -> list[float]:
  """`n` comma-separated numbers of option --`name`; SystemExit says what is wrong."""
  try:
    values = [float(x) for x in text.split(",")]
  except ValueError:
    raise SystemExit(f"error: --{name} must be {n} comma-separated numbers, got {text!r}")
  if len(values) != n:
    raise SystemExit(f"error: --{name} must be {n} comma-separated numbers, got {len(values)}")
  return values


def parse_object(name: str) -> PlanarObject:
  """The object of --object: a preset name or a JSON object file."""
  try:
    return load_object(name)
  except ValueError as e:
    raise SystemExit(f"error: {e}")
