"""The XLA options of programs whose first result matters more than their throughput.

On a CPU, XLA's MLIR fusion emitters (its default) take about twice the CPU
time of its LLVM IR emitters to compile a single plan's program, which then
runs as fast; batched plans and coupled slides run 20-40% slower with the
LLVM IR emitters (experiments/ablations/latency_options_everywhere/). A script
that plans once, or a closed loop that plans a few times, waits for the
compile; a sweep waits for the throughput. So `plan` and a single object's
`identify` compile with `latency_options()`, and `plan_batch`, batched fits,
sweeps and the slide models keep XLA's defaults. Elsewhere than a CPU, where
the installed jaxlib does not know the option, or with
$JAXPOKE_XLA_DEFAULTS=1, every program keeps XLA's defaults.
"""

from __future__ import annotations

import functools
import logging
import os

import jax
import numpy as np

log = logging.getLogger(__name__)

LATENCY_CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


@functools.cache
def latency_options() -> dict | None:
  """Options for `Lowered.compile` of a latency-bound program (None: XLA's defaults).

  Decided once per process, at the first compile: LATENCY_CPU_OPTIONS on a
  CPU whose jaxlib accepts them."""
  if os.environ.get("JAXPOKE_XLA_DEFAULTS", "").strip().lower() in ("1", "on", "true", "yes"):
    return None
  if jax.default_backend() != "cpu":
    return None
  try:
    jax.jit(lambda x: x + 1).lower(np.float32(0)).compile(LATENCY_CPU_OPTIONS)
  except Exception as error:  # a jaxlib without the option: XLA's defaults
    log.debug("XLA options %s not accepted (%s); compiling with XLA's defaults",
              LATENCY_CPU_OPTIONS, error)
    return None
  return dict(LATENCY_CPU_OPTIONS)
