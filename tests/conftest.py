"""Shared test setup: 2 cores, so keep XLA from oversubscribing them."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")
os.environ.setdefault("MPLBACKEND", "Agg")
