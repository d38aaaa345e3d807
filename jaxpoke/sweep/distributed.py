"""Joining a multi-host sweep: `init_distributed()`.

This module imports nothing of jaxpoke, so a launcher can load it by path and
call it before anything touches a JAX device (`jax.distributed.initialize`
must come first, and importing the jaxpoke package builds TABLE_I on the
default device): experiments/sweep_launch.py does exactly that.
"""

from __future__ import annotations

import os

import jax


def _check_backend_untouched() -> None:
  from jax._src import xla_bridge

  if xla_bridge.backends_are_initialized():
    raise RuntimeError(
        "a multi-host sweep must call jax.distributed.initialize() before JAX touches a "
        "device, and importing jaxpoke already did (it builds TABLE_I on the device): "
        "launch with `python experiments/sweep_launch.py CONFIG ...`, which joins first")


def init_distributed(environ: dict | None = None) -> tuple[int, int]:
  """Joins a multi-host run if the environment asks for one; (index, count).

  Reads JAX_COORDINATOR_ADDRESS (host:port of process 0), JAX_NUM_PROCESSES
  and JAX_PROCESS_ID, and passes them to `jax.distributed.initialize`; with
  none of them set but a SLURM or Open MPI job of several tasks, lets JAX
  detect the cluster. Otherwise a single process: (0, 1), nothing started.
  Call it before any other JAX work of the process.
  """
  env = os.environ if environ is None else environ
  names = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
  given = [n for n in names if env.get(n)]
  if jax.distributed.is_initialized():
    return jax.process_index(), jax.process_count()
  if given:
    missing = [n for n in names if not env.get(n)]
    if missing:
      raise ValueError(f"multi-host run: {', '.join(given)} set but {', '.join(missing)} "
                       "missing (set all three)")
    try:
      count, index = int(env["JAX_NUM_PROCESSES"]), int(env["JAX_PROCESS_ID"])
    except ValueError:
      raise ValueError("JAX_NUM_PROCESSES and JAX_PROCESS_ID must be integers") from None
    if not 0 <= index < count:
      raise ValueError(f"JAX_PROCESS_ID must be in [0, {count}), got {index}")
    _check_backend_untouched()
    jax.distributed.initialize(coordinator_address=env["JAX_COORDINATOR_ADDRESS"],
                               num_processes=count, process_id=index)
  elif (int(env.get("SLURM_NTASKS", "1") or 1) > 1
        or int(env.get("OMPI_COMM_WORLD_SIZE", "1") or 1) > 1):
    _check_backend_untouched()
    jax.distributed.initialize()
  return jax.process_index(), jax.process_count()
