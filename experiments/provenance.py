"""Where a result came from, for the JSON of every experiment script.

provenance() returns the git commit (and whether the tree had changes), the
exact command line, the machine, the package versions and a UTC time; each
script writes it under the top-level key "provenance", so that a number in
experiments/results/ can be traced to the code and machine that made it.
describe() is the shorter machine description the benchmarks keep under
"machine" (with the load average: other jobs on a shared machine inflate
timings).
"""

from __future__ import annotations

import datetime
import os
import platform
import shlex
import socket
import subprocess
import sys
from importlib.metadata import PackageNotFoundError, version

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Distribution names as pip spells them (pin is pinocchio's wheel).
PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "optax", "osqp", "pin", "ruckig")


def cpu_name() -> str:
  cpu = platform.processor() or platform.machine()
  try:
    with open("/proc/cpuinfo") as f:
      cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
  except (OSError, StopIteration):
    pass
  return cpu


def package_versions() -> dict:
  versions = dict(python=platform.python_version())
  for name in PACKAGES:
    try:
      versions[name] = version(name)
    except PackageNotFoundError:
      versions[name] = None  # not installed: say so rather than leave it out
  return versions


def git_state(root: str = ROOT) -> dict:
  """HEAD's commit and whether `git status --porcelain` lists anything."""
  def git(*args):
    return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                          check=True).stdout
  try:
    return dict(commit=git("rev-parse", "HEAD").strip(),
                dirty=bool(git("status", "--porcelain").strip()))
  except (OSError, subprocess.CalledProcessError):
    # Not a git checkout (a copy sent to another machine): the sender names
    # its commit in $JAXPOKE_COMMIT, recorded as such.
    sent = os.environ.get("JAXPOKE_COMMIT")
    return dict(commit=sent, dirty=None, commit_from="JAXPOKE_COMMIT" if sent else None)


def machine() -> dict:
  """CPU, cores, platform, host; JAX's backend and devices only if the script loaded
  JAX (importing it here would cost seconds and pick a device for scripts without it)."""
  out = dict(host=socket.gethostname(), cpu=cpu_name(), cores=os.cpu_count(),
             platform=platform.platform(), load_average=os.getloadavg())
  jax = sys.modules.get("jax")
  if jax is not None:
    devices = jax.local_devices()
    out.update(backend=jax.default_backend(), device=str(devices[0].device_kind),
               n_devices=len(devices))
  return out


def provenance() -> dict:
  return dict(
    **git_state(),
    command=" ".join(["python"] + [shlex.quote(a) for a in sys.argv]),
    machine=machine(),
    versions=package_versions(),
    utc=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
  )


def describe(**extra) -> dict:
  """CPU model, cores, JAX backend and devices, versions, and the load average."""
  import jax

  devices = jax.local_devices()
  versions = {}
  for name in ("mujoco", "mujoco_mjx"):  # MJX changes behaviour between releases
    try:
      versions[name] = version(name.replace("_", "-"))
    except PackageNotFoundError:
      pass
  return dict(host=socket.gethostname(), cpu=cpu_name(), cores=os.cpu_count(),
              platform=platform.platform(), python=platform.python_version(),
              jax=jax.__version__, **versions, backend=jax.default_backend(),
              device=str(devices[0].device_kind), n_devices=len(devices),
              load_average=os.getloadavg(), **extra)
