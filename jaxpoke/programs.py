"""Compiled programs kept on disk, so that a new process skips tracing and XLA.

A plan or a fit is one jit-compiled program that takes seconds to trace and
compile on a CPU and milliseconds to run. JAX's persistent compilation cache
saves the XLA step only: a new process still traces the Python and lowers it
to find the cache entry. `Program` keeps the compiled executable itself
(`jax.experimental.serialize_executable`) under
`jaxpoke.cache.cache_dir() / "programs"` and loads it back in a fraction of
a second.

A stored executable is used only where everything that shaped it matches:
the program's name and static options, the arguments' tree structure,
shapes, dtypes and shardings, jaxpoke's source (a hash of every module),
the versions of jax and jaxlib, the backend and its devices, the XLA flags,
a few JAX options and, on a CPU, the processor's instruction-set flags (an
executable built for one CPU can crash on another: shared home directories
on clusters). Anything else compiles afresh and is stored beside the
others. It is loaded onto the devices it was compiled for.

A latency-bound program compiles with `jaxpoke.compiler.latency_options()`,
the others with XLA's defaults. Called with traced arguments (inside a
user's `jit`, `vmap` or `grad`), a `Program` is the plain jitted function.
$JAXPOKE_PROGRAM_CACHE=0 turns the disk off (programs are then compiled
once per process, as by `jax.jit`).
The files are pickles (the executable and its argument trees): keep the
cache directory as private as the rest of your home directory.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import pickle
import platform
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jaxlib
import numpy as np
from jax.experimental import serialize_executable

from jaxpoke.cache import cache_dir
from jaxpoke.compiler import latency_options

log = logging.getLogger(__name__)

# Bumped when the file layout below changes.
_FORMAT = 3
_CONFIG_OPTIONS = ("jax_enable_x64", "jax_default_matmul_precision", "jax_numpy_dtype_promotion",
                   "jax_threefry_partitionable", "jax_default_prng_impl")
_ENVIRONMENT: dict[str, str] = {}
_JAX_CACHE_HITS = {"n": 0}


def _count_jax_cache_hits(event: str, **_) -> None:
  if event == "/jax/compilation_cache/cache_hits":
    _JAX_CACHE_HITS["n"] += 1


jax.monitoring.register_event_listener(_count_jax_cache_hits)


def program_cache_enabled() -> bool:
  """Whether compiled programs are read from and written to disk."""
  return os.environ.get("JAXPOKE_PROGRAM_CACHE", "1").strip().lower() not in ("0", "off", "false",
                                                                              "no")


def program_dir() -> Path:
  """Where compiled programs are stored (not created here)."""
  return cache_dir() / "programs"


@functools.cache
def _source_hash() -> str:
  """sha256 of every jaxpoke module: an edited checkout never loads a stale program."""
  root = Path(__file__).resolve().parent
  digest = hashlib.sha256()
  for path in sorted(root.rglob("*.py")):
    digest.update(str(path.relative_to(root)).encode())
    digest.update(path.read_bytes())
  return digest.hexdigest()


def _cpu_flags() -> str:
  try:
    with open("/proc/cpuinfo") as f:
      for line in f:
        if line.startswith(("flags", "Features")):
          return line.split(":", 1)[1].strip()
  except OSError:
    pass
  return f"{platform.machine()} {platform.processor()}"


def _environment() -> dict[str, str]:
  """What every stored program of this process depends on (computed once)."""
  if not _ENVIRONMENT:
    backend = jax.devices()[0].client
    _ENVIRONMENT.update(
      format=str(_FORMAT), source=_source_hash(), jax=jax.__version__,
      jaxlib=jaxlib.__version__,
      backend=f"{jax.default_backend()} {backend.platform_version}",
      devices=" ".join(sorted({d.device_kind for d in jax.devices()})),
      xla_flags=os.environ.get("XLA_FLAGS", ""),
      options=repr([(o, getattr(jax.config, o, None)) for o in _CONFIG_OPTIONS]))
    if jax.default_backend() == "cpu":
      _ENVIRONMENT["cpu"] = _cpu_flags()
  return _ENVIRONMENT


def _signature(treedef, leaves) -> str:
  return repr((str(treedef), [(str(jax.typeof(x)), str(getattr(x, "sharding", None)))
                              for x in leaves]))


class Program:
  """`jax.jit(fn)` whose compiled executables persist across processes.

  name: a readable file-name prefix (letters, digits, '-', '_').
  options: the static options `fn` was built with (its closure), as a string
    that changes whenever the program would.
  latency: whether its first result matters more than its throughput (one
    plan, one fit): it then compiles with `latency_options()`.
  """

  def __init__(self, name: str, fn: Callable, options: str = "", latency: bool = False):
    self.name = name
    self.options = options
    self.latency = latency
    self._fn = fn
    self._executables: dict[Any, Any] = {}

  @functools.cached_property
  def jitted(self):
    """The plain `jax.jit` of the function (built at first use: naming it hashes
    jaxpoke's source, which import time should not pay)."""
    return self._named_jit(_source_hash()[:12])

  def _named_jit(self, suffix: str):
    # The name is the compiled module's, part of JAX's own cache key: named for
    # jaxpoke's source, an edit misses JAX's persistent cache too.
    fn = self._fn

    def program(*args):
      return fn(*args)

    program.__name__ = program.__qualname__ = f"{self.name.replace('-', '_')}_{suffix}"
    return jax.jit(program)

  def __call__(self, *args):
    leaves, treedef = jax.tree.flatten(args)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
      return self.jitted(*args)
    return self._executable(treedef, leaves, args)(*args)

  def compiled(self, *args):
    """The executable for these (concrete) arguments: loaded, or compiled and stored."""
    leaves, treedef = jax.tree.flatten(args)
    return self._executable(treedef, leaves, args)

  def _executable(self, treedef, leaves, args):
    # A cheap in-memory key; the disk's (jax.typeof of every leaf) only on a miss.
    # The sharding too: an executable is compiled for its inputs' placement.
    key = (treedef, tuple((getattr(x, "shape", ()), getattr(x, "dtype", type(x)),
                           getattr(x, "weak_type", False), getattr(x, "sharding", None))
                          for x in leaves))
    if key not in self._executables:
      self._executables[key] = self._load_or_compile(_signature(treedef, leaves), args)
    return self._executables[key]

  def _compiler_options(self):
    return latency_options() if self.latency else None

  def lower(self, *args):
    """The jitted function's `lower` (for inspection and benchmarks)."""
    return self.jitted.lower(*args)

  def _path(self, signature: str) -> Path:
    key = repr((self.name, self.options, signature, sorted(_environment().items()),
                self._compiler_options()))
    return program_dir() / f"{self.name}-{hashlib.sha256(key.encode()).hexdigest()[:24]}.xla"

  def _load_or_compile(self, signature: str, args):
    if not program_cache_enabled():
      return self.jitted.lower(*args).compile(self._compiler_options())
    path = self._path(signature)
    if path.exists():
      start = time.perf_counter()
      try:
        with open(path, "rb") as f:
          needs, payload = pickle.load(f)
        if needs.get("lapack") and not _lapack_ready():
          raise RuntimeError("LAPACK could not be initialised")
        # On the devices it was compiled for (by default it would span them all).
        by_id = {d.id: d for d in jax.devices()}
        devices = [by_id[i] for i in needs["devices"]]
        executable = serialize_executable.deserialize_and_load(*payload,
                                                               execution_devices=devices)
        log.debug("loaded program %s from %s in %.2f s", self.name, path,
                  time.perf_counter() - start)
        return executable
      except Exception as error:  # a truncated or foreign file: compile it again
        log.warning("compiled program %s unreadable (%s: %s); compiling it again", path,
                    type(error).__name__, error)
    start, hits = time.perf_counter(), _JAX_CACHE_HITS["n"]
    executable = self.jitted.lower(*args).compile(self._compiler_options())
    log.debug("compiled program %s in %.2f s", self.name, time.perf_counter() - start)
    if _JAX_CACHE_HITS["n"] != hits:
      # Loaded from JAX's own persistent cache: such an executable serialises
      # without its kernels (loading it back fails with "Function ... not
      # found"). A copy under a one-off name misses that cache and compiles.
      log.debug("program %s came from JAX's compilation cache; compiling one to store",
                self.name)
      executable = self._named_jit(f"{_source_hash()[:12]}_{os.urandom(4).hex()}").lower(
        *args).compile(self._compiler_options())
    _store(path, executable)
    return executable


def _lapack_ready() -> bool:
  """Loads LAPACK for an executable that calls it (False where it cannot).

  On a CPU, jaxlib loads LAPACK's functions only when a program using them is
  lowered; an executable loaded from disk without that crashes at its first
  LAPACK call. Where this cannot be done, the program is compiled instead.
  """
  try:
    from jaxlib import lapack  # here: a jaxlib without it only disables loading

    lapack.prepare_lapack_call("getrf_ffi", np.float32)  # loads every LAPACK symbol once
    return True
  except Exception as error:
    log.debug("LAPACK not initialised (%s); compiled programs are not loaded", error)
    return False


def _store(path: Path, executable) -> None:
  """Writes the executable atomically; a cache that cannot be written is skipped."""
  try:
    payload = serialize_executable.serialize(executable)
    needs = {"lapack": jax.default_backend() == "cpu" and "lapack_" in executable.as_text(),
             "devices": [d.id for d in executable.runtime_executable().local_devices()]}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
      with os.fdopen(fd, "wb") as f:
        pickle.dump((needs, payload), f, protocol=pickle.HIGHEST_PROTOCOL)
      os.replace(tmp, path)
    except BaseException:
      os.unlink(tmp)
      raise
  except Exception as error:  # read-only home, a backend without serialisation, ...
    log.debug("compiled program not stored at %s (%s: %s)", path, type(error).__name__, error)
