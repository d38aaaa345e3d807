"""Large parameter sweeps, sharded over devices and hosts, resumable.

A sweep evaluates one task over a design of cases: "slide" (a body-frame
twist -> rest pose, with model energy/coupled/fast), "poke" (an impulse at
contour point u and angle -> twist -> rest pose) or "plan" (start, goal ->
the planner's plan). Each case may have its own object (mass, box length
and width, cylinder radius, support spread, mu_d, mu_s), built inside jit.

    from jaxpoke import sweep
    cfg = sweep.load_config("experiments/sweep_reach.toml")
    status = sweep.run_sweep(cfg, "out/reach")   # resumes if out/reach exists
    rows = sweep.read_results("out/reach")       # dict of numpy columns, by case

Config (TOML)::

    task = "poke"            # "slide" | "poke" | "plan"
    model = "coupled"        # "energy" | "coupled" | "fast" (default: coupled; plan: fast)
    chunk_size = 8192        # cases per chunk file (default "auto": ~64 MB of output)
    block_size = 512         # cases per device per step (default "auto": by backend)

    [object]                 # preset = "box1" .. "box4" | "cylinder" | "prism",
    preset = "box1"          # or a factory spec: shape = "box", mass = 0.21, size = [..], ...

    [design]
    kind = "grid"            # "grid" (every combination, last axis fastest) | "random"
    # count = 100000         # random only
    # seed = 0               # random only

    [design.axes]            # grid: a list, or {start, stop, num, log = false, endpoint = true}
    mu_d = {start = 0.1, stop = 0.6, num = 26}
    impulse = {start = 0.02, stop = 0.3, num = 29}
    # random: {low, high, log = false}, or values = [...] drawn uniformly

    [fixed]                  # parameters that do not vary (others take defaults)
    u = 0.125
    angle = 0.0

    [plan]                   # task "plan" only
    method = "hybrid"        # and max_pokes, symmetry, seed, tolerance = [m, rad],
    max_pokes = 4            # weights = [w1, w2, w3], budget = {...}, workspace =
                             # "default" | "none", max_impulse, cone_fraction

Parameters (`PARAMS` gives units): object: mass, length, width (box), radius
(cylinder), spread, mu_d, mu_s; slide: vx, vy, omega; poke: u, angle,
impulse or tool_speed (the other is derived by eq. 15 with e_r and
directional_mass), e_r, directional_mass, corner_margin, x0, y0, theta0;
plan: x0, y0, theta0, gx, gy, gtheta, tool_speed, e_r, directional_mass
(they set each case's impulse bound, eq. 15). Mass scales the inertia
(sqrt(I/m) is kept); length/width/radius resize the object (`scaled_box`).
The "fast" model's SlideTable is built once for the base object: it
follows mass, mu_d and mu_s (the table depends only on the support and I/m),
not a shape or spread sweep (refused: use "coupled").

Output: OUT/data/chunk-NNNNNNNN.parquet, one row per case: `case`, every
parameter, the task's outputs (`columns(cfg)`); OUT/manifest/pNNNN.jsonl;
OUT/sweep.json; OUT/COMPLETE when done. See `store` for the commit protocol.

Devices: each chunk is sharded over a 1-D mesh ("cases") of the local
devices with `jax.shard_map`. Rows are the same bit for bit on any N >= 2
devices (the same SPMD step on each); on 1 device XLA compiles without the
partitioner and the rows agree within rtol 1e-5, atol 1e-6 (m or rad).
`runner` says more; tests/test_sweep.py checks both.

Hosts (each host writes its own chunks; no collectives, a shared
filesystem for OUT)::

    # on every host h = 0 .. N-1, same config and --out on a shared filesystem:
    export JAX_COORDINATOR_ADDRESS=host0.example:8476   # process 0's host:port
    export JAX_NUM_PROCESSES=N
    export JAX_PROCESS_ID=h
    jaxpoke sweep sweep.toml --out /shared/sweeps/reach

    # under SLURM (srun -N N --ntasks-per-node=1) leave the three unset:
    # init_distributed() lets jax.distributed.initialize() detect the cluster.

`init_distributed()` reads those variables; host h computes the chunks
c = h (mod N) not yet on disk. A killed host (or all of them) restarts with
the same command and loses nothing: every finished chunk is on disk. A
restart with another N (or other devices) still fills exactly the missing
chunks, with the same rows.
"""

from jaxpoke.sweep.cli import add_parser, run
from jaxpoke.sweep.config import (PARAMS, TASK_PARAMS, TASKS, Axis, ConfigError, SweepConfig,
                                  auto_chunk_size, columns, load_config, parse_config)
from jaxpoke.sweep.runner import (ChunkDone, Evaluator, SweepStatus, block_size_for, evaluate,
                                  init_distributed, run_sweep)
from jaxpoke.sweep.store import Store, read_meta, read_results
from jaxpoke.sweep.tasks import case_object, scaled_box

__all__ = [
    "PARAMS", "TASKS", "TASK_PARAMS", "Axis", "ChunkDone", "ConfigError", "Evaluator", "Store",
    "SweepConfig", "SweepStatus", "add_parser", "auto_chunk_size", "block_size_for",
    "case_object", "columns", "evaluate", "init_distributed", "load_config", "parse_config",
    "read_meta", "read_results", "run", "run_sweep", "scaled_box",
]
