"""Shared test setup: 2 cores, so keep XLA from oversubscribing them."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")
os.environ.setdefault("MPLBACKEND", "Agg")

from hypothesis import settings  # noqa: E402

# CI runs the same examples every time, so a red build always reproduces.
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
  settings.load_profile("ci")
