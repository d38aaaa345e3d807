"""Launches `jaxpoke sweep` on one host of a multi-host run (or alone).

Joins the run (`jaxpoke.sweep.distributed.init_distributed`, loaded by path so
that nothing of jaxpoke touches a JAX device first), then runs the sweep CLI
with the same arguments:

  JAX_COORDINATOR_ADDRESS=host0:8476 JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=0 \\
    python experiments/sweep_launch.py experiments/sweep_reach.toml --out /shared/reach

Without the three variables (and outside SLURM / Open MPI) it is a plain
single-host `jaxpoke sweep`.
"""

import importlib.util
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
PATH = os.path.join(HERE, os.pardir, "jaxpoke", "sweep", "distributed.py")


def main(argv=None) -> int:
  spec = importlib.util.spec_from_file_location("_jaxpoke_sweep_distributed", PATH)
  distributed = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(distributed)
  distributed.init_distributed()
  from jaxpoke.sweep.cli import main as sweep_main  # JAX may touch devices from here on

  return sweep_main(argv)


if __name__ == "__main__":
  sys.exit(main())
