"""What machine a benchmark ran on, for its JSON (shared by the scripts here)."""

from __future__ import annotations

import os
import platform
import socket


def describe(**extra) -> dict:
  """CPU model, cores, JAX backend and devices, versions, and the load average
  (other jobs on a shared machine inflate timings)."""
  import jax

  cpu = platform.processor() or platform.machine()
  try:
    with open("/proc/cpuinfo") as f:
      cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
  except (OSError, StopIteration):
    pass
  devices = jax.local_devices()
  from importlib.metadata import PackageNotFoundError, version

  versions = {}
  for name in ("mujoco", "mujoco_mjx"):  # MJX changes behaviour between releases
    try:
      versions[name] = version(name.replace("_", "-"))
    except PackageNotFoundError:
      pass
  return dict(host=socket.gethostname(), cpu=cpu, cores=os.cpu_count(),
              platform=platform.platform(), python=platform.python_version(),
              jax=jax.__version__, **versions, backend=jax.default_backend(),
              device=str(devices[0].device_kind), n_devices=len(devices),
              load_average=os.getloadavg(), **extra)
