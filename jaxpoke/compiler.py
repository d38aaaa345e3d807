"""The XLA options jaxpoke compiles its own programs with.

On a CPU, XLA's MLIR fusion emitters (its default) spend about twice as long
compiling a plan as its LLVM IR emitters, for programs that run as fast
(experiments/bench_compile.py). A fresh process pays that compile before its
first plan, so jaxpoke's programs (plans, fits, slide tables) ask for the
LLVM IR emitters on a CPU. Elsewhere, or where the installed jaxlib does not
know the option, XLA's defaults apply. A user's own `jax.jit` around jaxpoke
compiles with the user's options. $JAXPOKE_XLA_DEFAULTS=1 keeps XLA's
defaults everywhere.
"""

from __future__ import annotations

import functools
import logging
import os

import jax
import numpy as np

log = logging.getLogger(__name__)

CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


@functools.cache
def compiler_options() -> dict | None:
  """The options for `jax.jit(..., compiler_options=)` on this backend (None: XLA's).

  Decided once per process, at the first compile: CPU_COMPILER_OPTIONS on a
  CPU whose jaxlib accepts them."""
  if os.environ.get("JAXPOKE_XLA_DEFAULTS", "").strip().lower() in ("1", "on", "true", "yes"):
    return None
  if jax.default_backend() != "cpu":
    return None
  try:
    jax.jit(lambda x: x + 1).lower(np.float32(0)).compile(compiler_options=CPU_COMPILER_OPTIONS)
  except Exception as error:  # a jaxlib without the option: XLA's defaults
    log.debug("XLA options %s not accepted (%s); compiling with XLA's defaults",
              CPU_COMPILER_OPTIONS, error)
    return None
  return dict(CPU_COMPILER_OPTIONS)


def jit(fn=None, **jit_kwargs):
  """`jax.jit(fn, **jit_kwargs)` compiled with `compiler_options()` where it is
  the outermost jit; inside another trace (a caller's jit, vmap or grad) the
  plain `jax.jit`, since JAX takes compiler options at the top level only.

  The options are decided at the first call, not at import (the backend is
  not started by importing jaxpoke). Usable as a decorator, with or without
  keyword arguments."""
  if fn is None:
    return functools.partial(jit, **jit_kwargs)
  plain = jax.jit(fn, **jit_kwargs)
  optioned = None

  @functools.wraps(fn)
  def call(*args, **kwargs):
    nonlocal optioned
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((args, kwargs))):
      return plain(*args, **kwargs)
    if optioned is None:
      options = compiler_options()
      optioned = plain if options is None else jax.jit(fn, compiler_options=options,
                                                        **jit_kwargs)
    try:
      return optioned(*args, **kwargs)
    except ValueError as error:  # concrete arguments, but inside a caller's trace
      if "top-level" not in str(error):
        raise
      return plain(*args, **kwargs)

  return call
