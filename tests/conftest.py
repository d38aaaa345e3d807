"""Shared test setup: 2 cores, so keep XLA from oversubscribing them."""

import atexit
import os
import shutil
import tempfile

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")
os.environ.setdefault("MPLBACKEND", "Agg")
# A cache of the run's own (compiled programs, slide tables, IK tables): a test
# never passes because an earlier run left a program on disk, and the user's
# cache is left alone. JAXPOKE_CACHE_DIR set by hand is kept.
if "JAXPOKE_CACHE_DIR" not in os.environ:
  _CACHE = tempfile.mkdtemp(prefix="jaxpoke-tests-")
  os.environ["JAXPOKE_CACHE_DIR"] = _CACHE
  atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)

from hypothesis import settings  # noqa: E402

# Every run draws the same examples, so a red build always reproduces and a
# fresh clone cannot fail on a draw nobody has seen (one did: see
# test_s2_scaling_law). JAXPOKE_HYPOTHESIS_RANDOM=1 explores new ones.
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI") or not os.environ.get("JAXPOKE_HYPOTHESIS_RANDOM"):
  settings.load_profile("ci")
