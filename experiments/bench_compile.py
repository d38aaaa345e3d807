"""Benchmark: time to first result of each entry point in a fresh process, and its kernel count.

A planner that solves in 3 ms but compiles for 14 s is slow for a script that
calls it once. For every entry point a user calls fresh (`slide` per model,
`plan` default / with the robot's impulse space / with its restarts,
`plan_batch`, `identify`, `identify_batch`, the demo's two planners, the
`jaxpoke plan` command) this runs a new Python process and times, from the
moment the process is spawned: the start of the interpreter, `import jax,
jaxpoke`, the set-up (inputs; the robot's impulse space for the episode's
options), the first call (trace + compile + run, `jax.block_until_ready`) and
a second call of the same shapes (run only). Each entry runs twice against
its own JAX persistent compilation cache (`JAX_COMPILATION_CACHE_DIR`, every
program cached: `jax_persistent_cache_min_compile_time_secs` 0): "cold" with
the folder empty, "warm" with the folder the cold run filled. Baselines of the
same run: `jax.jit(lambda x: x + 1)` (the fixed cost of a process that
imports jaxpoke) and a plain CEM plan.

Every program the process compiles (or loads from the cache) is recorded
through a wrapper of `jax._src.compiler.compile_or_get_cached` (read-only: the
executables are kept, their optimized HLO read after the timings) and the
`jax.monitoring` duration events (trace, lowering to MLIR, XLA compile per
program). `sequential_kernels(hlo_text)` counts the kernels a program launches
one after another: a GPU's latency proxy (about 5 us a launch), counted on the
CPU's optimized HLO (XLA:GPU fuses differently, so it is an estimate):

- every executed instruction of the entry computation counts 1, but
  parameter, constant, tuple, get-tuple-element, bitcast (and the
  scheduling-only after-all, add-dependency, opt-barrier, domain) count 0;
- a fusion counts 1 (its fused computation is one kernel), so do reduce,
  sort, scatter, custom-call, copy and the rest;
- a while counts trip_count x (body + condition), the trip count from its
  backend_config "known_trip_count"; a loop without one counts once and is
  flagged (unknown_trip_loops);
- call recurses; conditional counts its costliest branch.

gpu_estimate drops the copies and counts each of jax.random's rolled threefry
loops (a CPU lowering; XLA:GPU runs threefry2x32 as one kernel) as one.
loop_breakdown() names the loops with the most kernels and their source lines.

JAXPOKE_CACHE_DIR points at a fresh folder per entry as well (shared by its
cold and warm runs); what the package writes there is listed: compiled
programs (`jaxpoke.programs`, loaded by the warm run without tracing or
XLA), slide tables and the robot's impulse space.

  .venv/bin/python experiments/bench_compile.py --out experiments/results
  .venv/bin/python experiments/bench_compile.py --entries trivial,plan --out /tmp/x
  .venv/bin/python experiments/bench_compile.py --quick --out experiments/results/quick
  .venv/bin/python experiments/bench_compile.py --baseline-rev f7e04a1 --out experiments/results

Writes bench_compile.json and .png (bench_compile_gpu.* on a GPU).
"""

from __future__ import annotations

# Only the standard library at the top: a child process times its own imports.
import argparse
import collections
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

# ---------------------------------------------------------------------------
# Sequential kernels of an optimized HLO module.

# Instructions that launch nothing.
FREE_OPCODES = frozenset({
  "parameter", "constant", "tuple", "get-tuple-element", "bitcast",
  "after-all", "add-dependency", "opt-barrier", "domain",
})
_HEADER = re.compile(r"^(ENTRY\s+)?%?([\w.\-]+)\s+\(")
_INSTRUCTION = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_OPCODE = re.compile(r"^([a-z][\w\-]*)\(")
_TRIP = re.compile(r'"known_trip_count"\s*:\s*\{\s*"n"\s*:\s*"?(\d+)"?')


def _attr(text: str, name: str) -> str | None:
  m = re.search(rf"\b{name}=%?([\w.\-]+)", text)
  return m.group(1) if m else None


def _split_type(rest: str) -> str:
  """What follows the result type of `rest` ('type opcode(...), attrs')."""
  if rest.startswith("("):
    depth = 0
    for i, c in enumerate(rest):
      depth += (c == "(") - (c == ")")
      if depth == 0:
        return rest[i + 1:].lstrip()
    return ""
  parts = rest.split(None, 1)
  return parts[1] if len(parts) > 1 else ""


def parse_hlo(hlo_text: str) -> tuple[dict, str | None]:
  """{computation: [(name, opcode, attributes text)]} and the entry computation's name."""
  computations: dict = {}
  entry = None
  current = None
  for line in hlo_text.splitlines():
    if current is None:
      m = _HEADER.match(line)
      if m and line.rstrip().endswith("{"):
        current = m.group(2)
        computations[current] = []
        if m.group(1):
          entry = current
      continue
    if line.strip() == "}":
      current = None
      continue
    m = _INSTRUCTION.match(line)
    if not m:
      continue
    body = _split_type(m.group(2).strip())
    op = _OPCODE.match(body)
    if op:
      computations[current].append((m.group(1), op.group(1), body))
  return computations, entry


# The rolled threefry2x32 loop (5 rounds) of jax.random on a CPU: one kernel on a GPU.
_RNG_LOOP = re.compile(r'op_name="[^"]*jit\((?:_uniform|_threefry_split|_threefry_fold_in|'
                       r'_random_bits|_threefry_random_bits|threefry_2x32|_randint|_gumbel|'
                       r'_bernoulli|_normal_real)\)(?:/(?!jit\()[^"/]*)*/while"')


def sequential_kernels(hlo_text: str) -> dict:
  """Kernels an optimized HLO module launches one after another (see the module doc).

  Returns dict(count=int, unknown_trip_loops=int (while loops without a known
  trip count, each counted once), loops=int (while instructions reached),
  by_opcode={opcode: count}, gpu_estimate=int: the count without copies and
  with each of jax.random's rolled threefry loops as one kernel (a CPU-only
  lowering: XLA:GPU runs threefry2x32 as one kernel), rng_loops=int: those
  loops' executions).
  """
  computations, entry = parse_hlo(hlo_text)
  if entry is None:
    raise ValueError("no ENTRY computation in the HLO text")
  memo: dict = {}
  unknown: set = set()
  loops: set = set()

  def cost(name: str, gpu: bool, stack=()) -> collections.Counter:
    if (name, gpu) in memo:
      return memo[(name, gpu)]
    if name in stack or name not in computations:
      return collections.Counter()
    total: collections.Counter = collections.Counter()
    inner = stack + (name,)
    for inst, opcode, text in computations[name]:
      if opcode in FREE_OPCODES or (gpu and opcode == "copy"):
        continue
      if opcode == "while":
        loops.add((name, inst))
        if gpu and _RNG_LOOP.search(text):
          total["threefry"] += 1
          continue
        trip = _TRIP.search(text)
        if trip is None:
          unknown.add((name, inst))
        n = int(trip.group(1)) if trip else 1
        per = cost(_attr(text, "body"), gpu, inner) + cost(_attr(text, "condition"), gpu, inner)
        total.update({k: n * v for k, v in per.items()})
      elif opcode == "call":
        total.update(cost(_attr(text, "to_apply") or _attr(text, "calls"), gpu, inner))
      elif opcode == "conditional":
        m = re.search(r"branch_computations=\{([^}]*)\}", text)
        branches = ([b.strip().lstrip("%") for b in m.group(1).split(",")] if m else
                    [b for b in (_attr(text, "true_computation"),
                                 _attr(text, "false_computation")) if b])
        costs = [cost(b, gpu, inner) for b in branches]
        if costs:
          total.update(max(costs, key=lambda c: sum(c.values())))
      else:
        total[opcode] += 1
    memo[(name, gpu)] = total
    return total

  counts = cost(entry, False)
  gpu = cost(entry, True)
  return dict(count=int(sum(counts.values())), unknown_trip_loops=len(unknown), loops=len(loops),
              by_opcode=dict(sorted(counts.items(), key=lambda kv: -kv[1])),
              gpu_estimate=int(sum(gpu.values())), rng_loops=int(gpu["threefry"]))


def _frames(hlo_text: str) -> dict:
  """{stack_frame_id: [(file, line, function), ... innermost first]} from the module's
  FileNames / FunctionNames / FileLocations / StackFrames tables (empty where absent)."""
  tables: dict = {}
  section = None
  for line in hlo_text.splitlines():
    if line in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
      section = line
      tables[section] = {}
      continue
    m = re.match(r"^(\d+) (.*)$", line)
    if section and m:
      tables[section][int(m.group(1))] = m.group(2)
    elif not line.strip() or line.startswith("%") or line.startswith("ENTRY"):
      section = None if line.strip() else section
  files, funcs = tables.get("FileNames", {}), tables.get("FunctionNames", {})

  def num(text, key):
    m = re.search(rf"{key}=(\d+)", text)
    return int(m.group(1)) if m else None
  locations = {}
  for i, text in tables.get("FileLocations", {}).items():
    locations[i] = (files.get(num(text, "file_name_id"), "?").strip('"'), num(text, "line"),
                    funcs.get(num(text, "function_name_id"), "?").strip('"'))
  raw = tables.get("StackFrames", {})
  out = {}
  for i in raw:
    chain, j, seen = [], i, set()
    while j in raw and j not in seen:
      seen.add(j)
      chain.append(locations.get(num(raw[j], "file_location_id")))
      parent = num(raw[j], "parent_frame_id")
      j = parent if parent != j else None
    out[i] = [c for c in chain if c]
  return out


def loop_breakdown(hlo_text: str, top: int = 8) -> list:
  """The while loops that launch the most kernels: [dict(op_name, source, trip,
  per_iteration, executions, total)], total = executions x trip x per_iteration,
  executions the product of the enclosing loops' trips. A loop nested in another
  counts inside its parent's total too."""
  computations, entry = parse_hlo(hlo_text)
  frames = _frames(hlo_text)
  per_iteration: dict = {}
  rows: dict = {}

  def kernels(name, stack=()):
    if name in per_iteration:
      return per_iteration[name]
    total = 0
    for inst, opcode, text in computations.get(name, []):
      if opcode in FREE_OPCODES or name in stack:
        continue
      if opcode == "while":
        trip = _TRIP.search(text)
        total += (int(trip.group(1)) if trip else 1) * (
          kernels(_attr(text, "body"), stack + (name,))
          + kernels(_attr(text, "condition"), stack + (name,)))
      elif opcode == "call":
        total += kernels(_attr(text, "to_apply") or _attr(text, "calls"), stack + (name,))
      elif opcode == "conditional":
        m = re.search(r"branch_computations=\{([^}]*)\}", text)
        branches = [b.strip().lstrip("%") for b in m.group(1).split(",")] if m else []
        total += max([kernels(b, stack + (name,)) for b in branches] or [0])
      else:
        total += 1
    per_iteration[name] = total
    return total

  def walk(name, executions, depth=0):
    if depth > 50:
      return
    for inst, opcode, text in computations.get(name, []):
      if opcode == "while":
        trip = _TRIP.search(text)
        n = int(trip.group(1)) if trip else 1
        body, cond = _attr(text, "body"), _attr(text, "condition")
        per = kernels(body) + kernels(cond)
        op = re.search(r'op_name="([^"]*)"', text)
        frame = re.search(r"stack_frame_id=(\d+)", text)
        chain = frames.get(int(frame.group(1)), []) if frame else []
        source = " < ".join(f"{os.path.basename(f)}:{ln} {fn}" for f, ln, fn in chain[:3])
        row = rows.setdefault((name, inst), dict(
          op_name=op.group(1) if op else inst, source=source, trip=n if trip else None,
          per_iteration=per, executions=0))
        row["executions"] += executions
        walk(body, executions * n, depth + 1)
        walk(cond, executions * n, depth + 1)
      elif opcode == "call":
        walk(_attr(text, "to_apply") or _attr(text, "calls"), executions, depth + 1)
      elif opcode == "conditional":
        m = re.search(r"branch_computations=\{([^}]*)\}", text)
        for b in ([b.strip().lstrip("%") for b in m.group(1).split(",")] if m else []):
          walk(b, executions, depth + 1)

  if entry is None:
    return []
  walk(entry, 1)
  for row in rows.values():
    row["total"] = row["executions"] * (row["trip"] or 1) * row["per_iteration"]
  return sorted(rows.values(), key=lambda r: -r["total"])[:top]


# ---------------------------------------------------------------------------
# Entry points (run in the child process).

START = (0.45, -0.1, 0.0)  # the demo's problem (jaxpoke.demo.DEFAULT_START / _GOAL)
GOAL = (0.6, 0.1, 0.8)
BATCH = 64
IDENTIFY_POKES = 20
BATCH_LOGS, BATCH_POKES = 16, 10

ENTRIES = {
  # name: (what, main program name (a prefix: jaxpoke.programs names a program
  # for the source's hash) or None for the costliest)
  "trivial": ("jax.jit(lambda x: x + 1) (baseline: the fixed per-process cost)", "jit__lambda"),
  "slide_energy": ("jaxpoke.slide(box1, twist, 'energy')", "jit_slide_energy"),
  "slide_coupled": ("jaxpoke.slide(box1, twist, 'coupled')", "jit_slide_coupled"),
  "slide_fast": ("jaxpoke.slide(box1, twist, 'fast') (builds the SlideTable)", "jit_slide_fast"),
  "plan_cem": ("jaxpoke.plan(box1, start, goal, method='cem') (baseline)", "jit_plan_"),
  "plan": ("jaxpoke.plan(box1, start, goal) (hybrid, default budget)", "jit_plan_"),
  "plan_robot_r1": ("plan(..., **planner_options(box1, EpisodeConfig()), restarts=1): "
                    "the episode's first search", "jit_plan_"),
  "plan_robot_r8": ("plan(..., **planner_options(box1, EpisodeConfig())) (8 restarts): "
                    "the episode's restarts", "jit_plan_"),
  "demo_planners": ("the demo's two planners in one process: planner_options, then the "
                    "restarts=1 and the 8-restart plan", "jit_plan_"),
  "plan_gpu_budget": ("jaxpoke.plan(box1, start, goal, budget=GPU_BUDGET) (what one plan "
                      "runs on a GPU)", "jit_plan_"),
  "plan_batch": (f"jaxpoke.plan_batch(box1, {BATCH} starts, {BATCH} goals)", "jit_plan_"),
  "identify": (f"jaxpoke.identify(box1, log of {IDENTIFY_POKES} pokes) (loaded from .npz)", None),
  "identify_batch": (f"jaxpoke.identify_batch({BATCH_LOGS} x box1, {BATCH_LOGS} logs of "
                     f"{BATCH_POKES} pokes)", None),
  "mjx_strike": ("the MJX Panda strike of tests/test_mjx.py: Box 1 at 3 masses, 330 steps "
                 "of 2 ms", "jit_strike"),
  "mjx_refine_cem": ("mjx_refiner(12 samples, 4 elites, 2 iterations).refine of a plan "
                     "(tests/test_mjx_refine.py; the plan is made in the set-up)", None),
  "mjx_refine_gn": ("mjx_gauss_newton(2 iterations).refine of a plan "
                    "(tests/test_mjx_refine.py; the plan is made in the set-up)", None),
  "cli_plan": ("`jaxpoke plan --goal ... --json` (the command, to its exit)", None),
  "cli_plan_robot": ("`jaxpoke plan --robot --goal ... --json` (the command, to its exit)", None),
  "cli_identify": ("`jaxpoke identify examples/box1_demo/poke_log.csv --object box1 --json` "
                   "(the command, to its exit)", None),
}
CLI_ENTRIES = {
  "cli_plan": ["plan", "--goal", ",".join(map(str, GOAL)), "--json", "-q"],
  "cli_plan_robot": ["plan", "--robot", "--goal", ",".join(map(str, GOAL)), "--json", "-q"],
  "cli_identify": ["identify", "examples/box1_demo/poke_log.csv", "--object", "box1", "--json",
                   "-q"],
}
NOTES = dict(
  cpu="CPU seconds (user + sys) beside the wall times, less sensitive to the other jobs of a "
      "loaded machine: cpu_to_first_result_s (the process's, to its first result), "
      "first_call_cpu_s, process_cpu_s (the whole process, from the parent's rusage); XLA may "
      "compile on several threads, so CPU can exceed wall on an idle machine",
  timing="time.time() from just before the process is spawned: startup_s (interpreter and this "
         "script's standard-library imports), import_s (import jax, jaxpoke), setup_s (inputs; "
         "planner_options for the robot's entries), first_call_s (trace, compile, run), "
         "time_to_first_result_s (spawn to the first result); second_call_s: the same call again",
  caches="cold: JAX_COMPILATION_CACHE_DIR a new empty folder; warm: the same folder after the "
         "cold run (every program cached: min compile time 0); JAXPOKE_CACHE_DIR a new folder "
         "per entry, shared by its cold and warm runs: the warm run loads jaxpoke's stored "
         "programs (programs/: no trace, no XLA), slide tables and IK tables "
         "(jaxpoke_cache_files lists what the package wrote there)",
  kernels="sequential_kernels() on the optimized CPU HLO of the entry's main program (see the "
          "script's docstring); 'programs' lists the programs compiled for the first result",
  compile="per phase: trace_s, lower_s, xla_compile_s summed over programs (jax.monitoring); "
          "programs: XLA compilations or cache loads",
)
MJX_ENTRIES = ("mjx_strike", "mjx_refine_cem", "mjx_refine_gn")
# The default run: all but the robot command, which repeats plan_robot_r8 behind the CLI,
# and the MJX programs (`--entries mjx_strike,mjx_refine_cem,mjx_refine_gn --name
# bench_compile_mjx`: minutes each).
DEFAULT_ENTRIES = tuple(n for n in ENTRIES if n != "cli_plan_robot" and n not in MJX_ENTRIES)
QUICK_ENTRIES = ("trivial", "slide_energy", "plan_cem", "plan")
PLANS = ("plan", "plan_cem", "plan_robot_r1", "plan_robot_r8", "demo_planners", "plan_batch")


def _setup(name: str, data_dir: str):
  """(setup details, [(label, call)]) of an entry: the calls its first result needs."""
  import jax
  import numpy as np

  import jaxpoke

  obj = jaxpoke.TABLE_I["box1"]
  start, goal = np.array(START), np.array(GOAL)
  details: dict = {}
  if name == "trivial":
    f = jax.jit(lambda x: x + 1)
    x = np.ones(3, np.float32)
    return details, [("call", lambda: f(x))]
  if name.startswith("slide_"):
    twist = np.array([0.3, 0.05, 1.0], np.float32)
    model = name.split("_", 1)[1]
    return details, [("call", lambda: jaxpoke.slide(obj, twist, model))]
  if name == "plan":
    return details, [("call", lambda: jaxpoke.plan(obj, start, goal))]
  if name == "plan_cem":
    return details, [("call", lambda: jaxpoke.plan(obj, start, goal, method="cem"))]
  if name == "plan_gpu_budget":
    from jaxpoke.planning.hybrid import GPU_BUDGET

    return details, [("call", lambda: jaxpoke.plan(obj, start, goal, budget=GPU_BUDGET))]
  if name in ("plan_robot_r1", "plan_robot_r8", "demo_planners"):
    from jaxpoke.sim.config import EpisodeConfig
    from jaxpoke.sim.replanner import planner_options

    t = time.perf_counter()
    options = planner_options(obj, EpisodeConfig())
    details["planner_options_s"] = time.perf_counter() - t
    key = jax.random.key(0)
    runs = {"plan_robot_r1": [1], "plan_robot_r8": [options["restarts"]],
            "demo_planners": [1, options["restarts"]]}[name]
    return details, [(f"restarts={r}", lambda r=r: jaxpoke.plan(
      obj, start, goal, key=key, **{**options, "restarts": r})) for r in runs]
  if name == "plan_batch":
    rng = np.random.default_rng(0)
    starts = start + rng.uniform(-1, 1, (BATCH, 3)) * (0.03, 0.03, 0.3)
    goals = goal + rng.uniform(-1, 1, (BATCH, 3)) * (0.03, 0.03, 0.3)
    return details, [("call", lambda: jaxpoke.plan_batch(obj, starts, goals))]
  if name == "identify":
    log = jaxpoke.load_log(os.path.join(data_dir, "identify_0.npz"))
    return details, [("call", lambda: jaxpoke.identify(obj, log))]
  if name == "identify_batch":
    logs = [jaxpoke.load_log(os.path.join(data_dir, f"batch_{i}.npz")) for i in range(BATCH_LOGS)]
    return details, [("call", lambda: jaxpoke.identify_batch([obj] * len(logs), logs))]
  if name == "mjx_strike":
    return details, [("call", _mjx_strike())]
  if name in ("mjx_refine_cem", "mjx_refine_gn"):
    return details, [("call", _mjx_refine(name.rsplit("_", 1)[1], details))]
  raise ValueError(f"unknown entry {name!r}")


def _mjx_strike():
  """The strike call of tests/test_mjx.py (its poke configuration from poking_ik)."""
  import jax
  import jax.numpy as jnp
  import numpy as np

  from jaxpoke import TABLE_I
  from jaxpoke.robot import poking_ik
  from jaxpoke.sim import mjx_rollout, mjx_scene

  scene = mjx_scene.load_scene()
  box = TABLE_I["box1"]
  ik = poking_ik((0.4165, 0.0, 0.082), (1.0, 0.0), impulse=0.12, object_mass=0.21,
                 restitution=0.11)[0]
  objects = [box.replace(mass=jnp.asarray(m)) for m in (0.2, 0.8, 2.0)]
  model, in_axes = mjx_scene.batch_model(scene, mjx_scene.box_params(objects))
  dt = float(scene.mj_model.opt.timestep)
  ref = mjx_rollout.strike_reference(ik.q, ik.joint_velocity, 1.0, np.zeros(7), dt,
                                     before=0.06, after=0.6)
  n = len(objects)
  refs = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), ref)
  qpos = jnp.concatenate([jnp.broadcast_to(ref.q[0], (n, 7)), mjx_scene.box_qpos(
    jnp.array([[0.55, 0.0, 0.0]] * n), float(box.size[2]))], -1)
  qvel = jnp.zeros((n, 13)).at[:, :7].set(ref.dq[0])
  strike = mjx_rollout.make_strike(scene, ref.q.shape[0])
  return lambda: strike(model, in_axes, qpos, qvel, refs)


def _mjx_refine(method: str, details: dict):
  """A refiner's refine of tests/test_mjx_refine.py's plan (planned here, in the set-up)."""
  import jax
  import mujoco
  import numpy as np
  from mujoco import mjx

  from jaxpoke import TABLE_I
  from jaxpoke.planning import make_problem, plan
  from jaxpoke.sim import mjx_refine, mjx_scene

  box = TABLE_I["box1"]
  start, goal = np.array([0.45, 0.05, 0.4]), np.array([0.62, -0.02, 0.9])
  t = time.perf_counter()
  analytic = plan(box, start, goal, key=jax.random.key(0))
  details["analytic_plan_s"] = time.perf_counter() - t
  mj_model = mujoco.MjModel.from_xml_string(mjx_scene.free_object_mjcf(box))
  refiner = (mjx_refine.mjx_refiner(mj_model, num_samples=12, num_elites=4, iterations=2)
             if method == "cem" else mjx_refine.mjx_gauss_newton(mj_model, iterations=2))
  model, problem = mjx.put_model(mj_model), make_problem(box, start, goal)
  return lambda: refiner.refine(model, problem, analytic, jax.random.key(1))


def _block(out):
  import jax
  try:
    jax.block_until_ready(out)
  except Exception:  # noqa: BLE001 - a host-side result (numpy, dataclass) is ready
    pass
  return out


def child(name: str, data_dir: str) -> dict:
  """One entry in this (fresh) process; the times are time.time() stamps and durations."""
  t_script = time.time()
  t = time.perf_counter()
  import jax
  import_jax_s = time.perf_counter() - t
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
  jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
  t = time.perf_counter()
  import jaxpoke  # noqa: F401
  import_jaxpoke_s = time.perf_counter() - t

  # Record every program compiled or loaded, and the compile-stage durations.
  programs: list = []
  phase = {"name": "import"}
  events: list = []
  try:
    from jax._src import compiler

    original = compiler.compile_or_get_cached

    def recorded(backend, computation, *args, **kwargs):
      exe = original(backend, computation, *args, **kwargs)
      programs.append(dict(phase=phase["name"], executable=exe))
      return exe

    compiler.compile_or_get_cached = recorded
  except (ImportError, AttributeError):
    pass
  jax.monitoring.register_event_duration_secs_listener(
    lambda event, seconds, **kw: events.append((phase["name"], event, seconds, kw.get("fun_name"))))
  jax.monitoring.register_event_listener(
    lambda event, **kw: events.append((phase["name"], event, None, None)))

  from jaxpoke.planning import trace_count

  out = dict(entry=name, t_script=t_script, import_jax_s=import_jax_s,
             import_jaxpoke_s=import_jaxpoke_s, backend=jax.default_backend(),
             import_cpu_s=time.process_time())
  phase["name"] = "setup"
  t, cpu = time.perf_counter(), time.process_time()
  details, calls = _setup(name, data_dir)
  out["setup_s"] = time.perf_counter() - t
  out["setup_cpu_s"] = time.process_time() - cpu
  out.update(details)
  traces0 = trace_count()
  phase["name"] = "first"
  t = time.perf_counter()
  parts = {}
  for label, call in calls:
    began = time.perf_counter()
    _block(call())
    parts[label] = time.perf_counter() - began
  out["first_call_s"] = time.perf_counter() - t
  out["t_first_result"] = time.time()
  out["cpu_to_first_result_s"] = time.process_time()
  out["first_call_cpu_s"] = out["cpu_to_first_result_s"] - cpu - out["setup_cpu_s"]
  out["first_call_parts_s"] = parts
  traces1 = trace_count()
  phase["name"] = "second"
  t = time.perf_counter()
  for _, call in calls:
    _block(call())
  out["second_call_s"] = time.perf_counter() - t
  out["planner_traces_first"] = traces1 - traces0
  out["planner_traces_second"] = trace_count() - traces1
  phase["name"] = "after"

  # Compile stages per phase.
  stages = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
            "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
            "/jax/core/compile/backend_compile_duration": "xla_compile_s"}
  per_phase: dict = {}
  for ph, event, seconds, _ in events:
    row = per_phase.setdefault(ph, collections.Counter())
    if event in stages:
      row[stages[event]] += seconds
      if event.endswith("backend_compile_duration"):
        row["programs"] += 1
    elif event == "/jax/compilation_cache/cache_hits":
      row["cache_hits"] += 1
    elif event == "/jax/compilation_cache/cache_misses":
      row["cache_misses"] += 1
  out["compile"] = {ph: dict(row) for ph, row in per_phase.items()}
  backend_times = collections.defaultdict(list)
  for ph, event, seconds, fun in events:
    if event == "/jax/core/compile/backend_compile_duration":
      backend_times[(ph, fun)].append(seconds)

  # Kernels of every program compiled for the first result (setup and first call).
  rows = []
  seen = collections.Counter()
  for p in programs:
    if p["phase"] not in ("setup", "first", "second"):
      continue
    try:
      module = p["executable"].hlo_modules()[0]
      text = module.to_string()
      k = sequential_kernels(text)
      row = dict(name=module.name, phase=p["phase"], kernels=k["count"],
                 gpu_estimate=k["gpu_estimate"], rng_loops=k["rng_loops"],
                 unknown_trip_loops=k["unknown_trip_loops"], loops=k["loops"],
                 by_opcode=dict(list(k["by_opcode"].items())[:6]))
      if k["count"] >= 100:
        row["top_loops"] = loop_breakdown(text, top=6)
    except Exception as e:  # noqa: BLE001 - keep the timings whatever the HLO says
      row = dict(name="?", phase=p["phase"], error=f"{type(e).__name__}: {e}")
    fun = "jit(" + row["name"][4:] + ")" if row["name"].startswith("jit_") else None
    times = backend_times.get((p["phase"], fun), [])
    if fun and seen[(p["phase"], fun)] < len(times):
      row["xla_compile_s"] = times[seen[(p["phase"], fun)]]
    seen[(p["phase"], fun)] += 1
    rows.append(row)
  out["programs"] = rows
  return out


def child_main(name: str, data_dir: str) -> None:
  try:
    out = child(name, data_dir)
  except Exception as e:  # noqa: BLE001 - the parent records the error
    import traceback
    out = dict(entry=name, error=f"{type(e).__name__}: {e}",
               traceback=traceback.format_exc()[-3000:])
  print("BENCH_COMPILE_RESULT " + json.dumps(out, default=float), flush=True)


# ---------------------------------------------------------------------------
# Parent: fresh processes, cold then warm, the report.

def _make_logs(data_dir: str) -> dict:
  """Synthetic box1 logs for the identification entries, written as .npz (timed by no one)."""
  code = f"""
import numpy as np, jaxpoke, os
from jaxpoke.synthetic import synthetic_logs
base = jaxpoke.TABLE_I["box1"]
rng = np.random.default_rng(0)
objs = [base.replace(mu_d=np.float32(m)) for m in rng.uniform(0.2, 0.5, {BATCH_LOGS})]
one = synthetic_logs([base], {IDENTIFY_POKES}, 1)[0]
jaxpoke.save_log(one, os.path.join({data_dir!r}, "identify_0.npz"), overwrite=True)
for i, log in enumerate(synthetic_logs(objs, {BATCH_POKES}, 2)):
  jaxpoke.save_log(log, os.path.join({data_dir!r}, f"batch_{{i}}.npz"), overwrite=True)
"""
  t = time.perf_counter()
  r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
  return dict(ok=r.returncode == 0, seconds=time.perf_counter() - t,
              error=r.stderr[-2000:] if r.returncode else None)


def _files(folder: str) -> list:
  out = []
  for root, _, names in os.walk(folder):
    out += [os.path.relpath(os.path.join(root, n), folder) for n in names]
  return sorted(out)


def run_once(name: str, jax_cache: str, own_cache: str, data_dir: str, timeout: float,
             code_root: str | None = None) -> dict:
  """One fresh process for `name`; times from its spawn."""
  env = dict(os.environ)
  env.update(JAX_COMPILATION_CACHE_DIR=jax_cache, JAXPOKE_CACHE_DIR=own_cache,
             JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
             JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0", MPLBACKEND="Agg")
  import resource

  before = len(_files(jax_cache))
  load_before = os.getloadavg()
  usage = resource.getrusage(resource.RUSAGE_CHILDREN)
  repo = code_root or os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  if code_root:  # the baseline's checkout, its own jaxpoke and its own child code
    env["PYTHONPATH"] = os.pathsep.join([code_root] + [p for p in [env.get("PYTHONPATH")] if p])
  if name in CLI_ENTRIES:
    cmd = [sys.executable, "-c", "import sys; from jaxpoke.cli import main; sys.exit(main())",
           *CLI_ENTRIES[name]]
  else:
    cmd = [sys.executable, os.path.join(repo, "experiments", "bench_compile.py"), "--child",
           name, "--data", data_dir]
  t0 = time.time()
  try:
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout, cwd=repo)
    wall = time.time() - t0
    stdout, stderr, rc = r.stdout, r.stderr, r.returncode
  except subprocess.TimeoutExpired as e:
    wall, rc = time.time() - t0, None
    stdout, stderr = (e.stdout or b"").decode(errors="replace"), "timeout"
  used = resource.getrusage(resource.RUSAGE_CHILDREN)
  row = dict(entry=name, process_wall_s=wall, returncode=rc, load_before=load_before,
             load_after=os.getloadavg(), cache_files_before=before,
             process_cpu_s=(used.ru_utime - usage.ru_utime) + (used.ru_stime - usage.ru_stime))
  if name in CLI_ENTRIES:
    try:
      result = json.loads(stdout)
      row.update(status=result.get("status"), cli_first_call_s=result.get("first_call_seconds"),
                 second_call_s=result.get("solve_seconds"))
    except (ValueError, AttributeError):
      row["error"] = f"rc {rc}: {stderr[-1500:]}"
    row["time_to_first_result_s"] = wall  # to the command's exit
  else:
    line = next((ln for ln in stdout.splitlines() if ln.startswith("BENCH_COMPILE_RESULT ")), None)
    if line is None:
      row["error"] = f"rc {rc}, no result: {stderr[-1500:]}"
    else:
      res = json.loads(line.split(" ", 1)[1])
      if "t_script" in res:
        res["startup_s"] = res.pop("t_script") - t0
        res["time_to_first_result_s"] = res.pop("t_first_result") - t0
        res["import_s"] = res["import_jax_s"] + res["import_jaxpoke_s"]
      row.update(res)
  row["cache_files_after"] = len(_files(jax_cache))
  row["jaxpoke_cache_files"] = _files(own_cache)[:20]
  return row


def _main_kernels(row: dict, main: str | None):
  """The kernels of the entry's main program(s): the named one (the largest of that
  name), else the program with the most kernels."""
  progs = [p for p in row.get("programs", []) if "kernels" in p and p["phase"] != "second"]
  named = [p for p in progs if main is None or p["name"].startswith(main)] or progs
  if not named:
    return None
  best = max(named, key=lambda p: p["kernels"])
  return dict(name=best["name"], kernels=best["kernels"], gpu_estimate=best.get("gpu_estimate"),
              rng_loops=best.get("rng_loops"),
              unknown_trip_loops=best["unknown_trip_loops"], loops=best["loops"],
              by_opcode=best.get("by_opcode"), top_loops=best.get("top_loops"),
              all_named=[p["kernels"] for p in named if p["name"] == best["name"]])


def summarise(name: str, cold: dict, warm: dict) -> dict:
  main = ENTRIES[name][1]
  row = dict(entry=name, what=ENTRIES[name][0])
  for label, r in (("cold", cold), ("warm", warm)):
    if r is None:
      continue
    if "error" in r:
      row[f"error_{label}"] = r["error"]
    keep = ("time_to_first_result_s", "process_wall_s", "startup_s", "import_s", "import_jax_s",
            "import_jaxpoke_s", "setup_s", "planner_options_s", "first_call_s",
            "cpu_to_first_result_s", "import_cpu_s", "setup_cpu_s", "first_call_cpu_s",
            "process_cpu_s",
            "first_call_parts_s", "second_call_s", "cli_first_call_s", "planner_traces_first",
            "planner_traces_second", "load_before", "load_after", "compile", "cache_files_after",
            "jaxpoke_cache_files", "status", "backend")
    row[label] = {k: r[k] for k in keep if k in r}
    if "programs" in r:
      first = [p for p in r["programs"] if p["phase"] in ("setup", "first")]
      row[label]["programs_compiled"] = len(first)
      row[label]["programs_in_second_call"] = sum(p["phase"] == "second" for p in r["programs"])
      if label == "cold":
        row["programs"] = sorted(first, key=lambda p: -p.get("xla_compile_s", 0))[:12]
  row["kernels"] = _main_kernels(cold if cold and "programs" in cold else (warm or {}), main)
  return row


def _ttfr(row, label="cold"):
  return (row.get(label) or {}).get("time_to_first_result_s")


def targets(rows: dict) -> list:
  out = []

  def add(name, value, limit, unit, what):
    out.append(dict(target=name, value=value, limit=limit, unit=unit, what=what,
                    passed=None if value is None else bool(value <= limit)))

  if "plan" in rows:
    add("cold time to first plan", _ttfr(rows["plan"]), 4.0, "s",
        "jaxpoke.plan in a new process with an empty cache, from the spawn to the plan "
        "(CPU seconds of the process to then: "
        f"{(rows['plan'].get('cold') or {}).get('cpu_to_first_result_s', float('nan')):.1f})")
  if "demo_planners" in rows:
    cold = rows["demo_planners"].get("cold") or {}
    share = None
    if "first_call_s" in cold:
      share = cold["first_call_s"] - cold["second_call_s"]
    add("demo compile share, cold", share, 20.0, "s",
        "the demo's two planners: their first calls less their second (the solves); "
        f"planner_options (the impulse space) took {cold.get('planner_options_s', 0):.1f} s more")
  colds = [rows[n].get("cold") or {} for n in MJX_ENTRIES if n in rows]
  if len(colds) == len(MJX_ENTRIES) and all("second_call_s" in c for c in colds):
    add("MJX strike and refiners' compile, cold", sum(
        c["first_call_s"] - c["second_call_s"] for c in colds), 120.0, "s",
        "first calls less second calls (trace, compile and the run's first-call overhead) of "
        + ", ".join(MJX_ENTRIES) + " with empty caches")
  for name in ("plan", "plan_robot_r1"):
    if name in rows and rows[name].get("kernels"):
      k = rows[name]["kernels"]
      add(f"sequential kernels of a single plan ({name})", k["kernels"], 200, "kernels",
          f"~5 us a launch on a GPU: 200 is about 1 ms (GPU estimate {k.get('gpu_estimate')}: "
          "no copies, jax.random's rolled threefry loops as one kernel)")
  return out


def plot(rows: dict, path: str, title: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import numpy as np

  names = [n for n in rows if _ttfr(rows[n]) is not None or _ttfr(rows[n], "warm") is not None]
  y = np.arange(len(names))
  fig, ax = plt.subplots(figsize=(10, 0.5 * len(names) + 1.8))
  h = 0.38
  for off, label, color in ((-h / 2, "cold", "tab:red"), (h / 2, "warm", "tab:blue")):
    vals = [_ttfr(rows[n], label) or 0 for n in names]
    imports = [((rows[n].get(label) or {}).get("startup_s", 0) or 0)
               + ((rows[n].get(label) or {}).get("import_s", 0) or 0) for n in names]
    ax.barh(y + off, vals, h, color=color, alpha=0.8,
            label=f"{label} cache: spawn to first result")
    ax.barh(y + off, imports, h, color="none", edgecolor="k", hatch="//", lw=0.5)
  from matplotlib.patches import Patch
  handles, _ = ax.get_legend_handles_labels()
  handles.append(Patch(facecolor="white", edgecolor="k", hatch="//",
                       label="of which interpreter start + import jax, jaxpoke"))
  for i, n in enumerate(names):
    k = rows[n].get("kernels")
    cold = _ttfr(rows[n]) or 0
    if k:
      flag = f", {k['unknown_trip_loops']} loops of unknown trip" if k["unknown_trip_loops"] else ""
      ax.text(cold, i - h / 2, f"  {cold:.1f} s, {k['kernels']:,} kernels (GPU est. "
              f"{k.get('gpu_estimate') or 0:,}){flag}", va="center", fontsize=8)
    else:
      ax.text(cold, i - h / 2, f"  {cold:.1f} s", va="center", fontsize=8)
  ax.set_yticks(y, names)
  ax.invert_yaxis()
  ax.set_xlabel("seconds from the process's spawn to the first result\n(kernels: sequential "
                "kernels of the entry's main program, counted on the CPU's optimized HLO)")
  ax.set_title(title, fontsize=9)
  ax.legend(handles=handles, loc="lower right", fontsize=8)
  ax.grid(axis="x", alpha=0.3)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


def table(rows: dict) -> str:
  head = (f"{'entry':16s} {'cold s':>7s} {'warm s':>7s} {'import':>6s} {'setup':>6s} "
          f"{'1st cold':>8s} {'cpu':>6s} {'1st warm':>8s} {'2nd s':>8s} {'progs':>5s} "
          f"{'xla s':>6s} "
          f"{'kernels':>8s} {'copies':>6s} {'gpu est':>7s}")
  lines = [head, "-" * len(head)]
  for n, r in rows.items():
    c, w = r.get("cold") or {}, r.get("warm") or {}
    k = r.get("kernels")
    ks = "-" if not k else f"{k['kernels']}" + ("?" if k["unknown_trip_loops"] else "")
    copies = "-" if not k else str((k.get("by_opcode") or {}).get("copy", 0))
    gpu = "-" if not k else str(k.get("gpu_estimate"))
    xla = sum(v.get("xla_compile_s", 0) for v in (c.get("compile") or {}).values())

    def f(v, fmt="{:.2f}"):
      return "-" if v is None else fmt.format(v)
    lines.append(
      f"{n:16s} {f(c.get('time_to_first_result_s')):>7s} {f(w.get('time_to_first_result_s')):>7s} "
      f"{f(c.get('import_s')):>6s} {f(c.get('setup_s')):>6s} {f(c.get('first_call_s')):>8s} "
      f"{f(c.get('first_call_cpu_s')):>6s} "
      f"{f(w.get('first_call_s')):>8s} {f(c.get('second_call_s'), '{:.4f}'):>8s} "
      f"{str(c.get('programs_compiled', '-')):>5s} {f(xla if c.get('compile') else None):>6s} "
      f"{ks:>8s} {copies:>6s} {gpu:>7s}"
      + (f"  ERROR {r.get('error_cold') or r.get('error_warm')}"[:120]
         if r.get("error_cold") or r.get("error_warm") else ""))
  return "\n".join(lines)


def main():
  p = argparse.ArgumentParser(description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", default="experiments/results")
  p.add_argument("--name", default="bench_compile",
                 help="the output's file name without _gpu.json / .json / .png")
  p.add_argument("--entries", default=None,
                 help=f"comma-separated entries among {', '.join(ENTRIES)} (default: all but "
                 "cli_plan_robot; trivial always runs)")
  p.add_argument("--quick", action="store_true",
                 help=f"only {', '.join(QUICK_ENTRIES)}")
  p.add_argument("--no-warm", action="store_true", help="cold runs only")
  p.add_argument("--timeout", type=float, default=600, help="[s] per process")
  p.add_argument("--baseline-rev", default=None, metavar="REV",
                 help="also run --baseline-entries at this git revision (a temporary worktree), "
                 "in the same run, and record each entry's time over the baseline's")
  p.add_argument("--baseline-entries", default="trivial,plan,plan_robot_r1,demo_planners,"
                 "identify,cli_plan,cli_identify", help="entries of the baseline run")
  p.add_argument("--replot", default=None, metavar="JSON",
                 help="redraw the PNG and reprint the table of a written JSON")
  p.add_argument("--child", default=None, help=argparse.SUPPRESS)
  p.add_argument("--data", default=None, help=argparse.SUPPRESS)
  args = p.parse_args()
  if args.child:
    return child_main(args.child, args.data)
  if args.replot:
    with open(args.replot) as f:
      out = json.load(f)
    return report(out, os.path.splitext(args.replot)[0] + ".png")

  sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
  from provenance import machine, provenance

  names = list(QUICK_ENTRIES if args.quick else DEFAULT_ENTRIES)
  if args.entries:
    names = [n.strip() for n in args.entries.split(",") if n.strip()]
    unknown = set(names) - set(ENTRIES)
    if unknown:
      p.error(f"unknown entries {sorted(unknown)}; known: {', '.join(ENTRIES)}")
  if "trivial" not in names:
    names.insert(0, "trivial")
  os.makedirs(args.out, exist_ok=True)
  root = tempfile.mkdtemp(prefix="bench_compile_")
  data_dir = os.path.join(root, "logs")
  os.makedirs(data_dir)
  out = dict(provenance=provenance(), machine=machine(), args=vars(args),
             load_average_start=os.getloadavg(), notes=NOTES)
  if {"identify", "identify_batch"} & set(names):
    out["logs"] = _make_logs(data_dir)
    print(f"logs for identify: {out['logs']['seconds']:.1f} s, ok={out['logs']['ok']}", flush=True)
  rows = {}
  try:
    for name in names:
      cold, warm, jax_cache = _cold_and_warm(name, os.path.join(root, name), data_dir, args,
                                             warm=not args.no_warm)
      rows[name] = summarise(name, cold, warm)
      rows[name]["jax_cache_files"] = len(_files(jax_cache))
      c, w = _ttfr(rows[name]), _ttfr(rows[name], "warm")
      k = rows[name].get("kernels")
      print(f"{name:16s} cold {c if c is None else round(c, 2)} s, warm "
            f"{w if w is None else round(w, 2)} s, kernels {k and k['kernels']}, load "
            f"{cold['load_before'][0]:.2f}" + (f"  ERROR {rows[name].get('error_cold')}"[:300]
                                              if rows[name].get("error_cold") else ""),
            flush=True)
    if args.baseline_rev:
      out["baseline"] = _baseline(args, root, data_dir)
  finally:
    shutil.rmtree(root, ignore_errors=True)
  for name, b in (out.get("baseline") or {}).get("entries", {}).items():
    for label in ("cold", "warm"):
      v, w = _ttfr(rows.get(name, {}), label), _ttfr(b, label)
      if v is not None and w:
        rows[name][label]["over_baseline"] = v / w
  base = _ttfr(rows["trivial"]) if "trivial" in rows else None
  base_warm = _ttfr(rows["trivial"], "warm") if "trivial" in rows else None
  for r in rows.values():
    for label, b in (("cold", base), ("warm", base_warm)):
      v = _ttfr(r, label)
      if v is not None and b:
        r[label]["over_trivial"] = v / b
        r[label]["beyond_trivial_s"] = v - b
    cem = rows.get("plan_cem", {}).get("cold", {}).get("time_to_first_result_s")
    if cem and _ttfr(r):
      r["cold"]["over_plan_cem"] = _ttfr(r) / cem
  out["entries"] = rows
  out["targets"] = targets(rows)
  out["load_average_end"] = os.getloadavg()
  backend = next((r[label]["backend"] for r in rows.values() for label in ("cold", "warm")
                  if "backend" in (r.get(label) or {})), None)
  out["machine"]["backend"] = backend
  suffix = "_gpu" if backend == "gpu" else ""
  path = os.path.join(args.out, f"{args.name}{suffix}.json")
  with open(path, "w") as f:
    json.dump(out, f, indent=1, default=float)
  report(out, os.path.join(args.out, f"{args.name}{suffix}.png"))
  print(f"wrote {path}")


def _cold_and_warm(name: str, folder: str, data_dir: str, args, warm: bool,
                   code_root: str | None = None):
  """The entry with empty caches, then (if warm) with the caches it filled:
  (cold, warm or None, the JAX cache folder)."""
  jax_cache, own_cache = os.path.join(folder, "jax"), os.path.join(folder, "jaxpoke")
  os.makedirs(jax_cache)
  os.makedirs(own_cache)
  runs = [run_once(name, jax_cache, own_cache, data_dir, args.timeout, code_root)
          for _ in range(2 if warm else 1)]
  return runs[0], (runs[1] if len(runs) > 1 else None), jax_cache


def _baseline(args, root: str, data_dir: str) -> dict:
  """The baseline entries at args.baseline_rev, each cold then warm as above."""
  repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  tree = os.path.join(root, "baseline_tree")
  commit = subprocess.run(["git", "rev-parse", args.baseline_rev], cwd=repo, check=True,
                          capture_output=True, text=True).stdout.strip()
  subprocess.run(["git", "worktree", "add", "--detach", tree, commit], cwd=repo, check=True,
                 capture_output=True)
  entries = {}
  try:
    for name in [n.strip() for n in args.baseline_entries.split(",") if n.strip()]:
      cold, warm, _ = _cold_and_warm(name, os.path.join(root, "baseline", name), data_dir, args,
                                     warm=True, code_root=tree)
      for r in (cold, warm):
        r.pop("programs", None)  # the kernels are the same programs' as above
      entries[name] = dict(cold=cold, warm=warm)
      print(f"baseline {name:16s} cold {_ttfr(entries[name])} s, warm "
            f"{_ttfr(entries[name], 'warm')} s", flush=True)
  finally:
    subprocess.run(["git", "worktree", "remove", "--force", tree], cwd=repo, capture_output=True)
  return dict(rev=args.baseline_rev, commit=commit, entries=entries)


def report(out: dict, png: str) -> None:
  """The PNG, the table and the targets of a result."""
  rows, m = out["entries"], out["machine"]
  plot(rows, png,
       f"Time to first result in a new process, {m['cores']} cores ({m['cpu']}); load average "
       f"{out['load_average_start'][0]:.1f} at the start, {out['load_average_end'][0]:.1f} at "
       f"the end")
  print(table(rows))
  for t in out["targets"]:
    v = t["value"]
    print(f"target {t['target']}: {'-' if v is None else round(v, 2)} {t['unit']} <= "
          f"{t['limit']} -> {'pass' if t['passed'] else 'FAIL'}")
  baseline = out.get("baseline")
  if baseline:
    print(f"against {baseline['rev']} ({baseline['commit'][:10]}), same run:")
    for name, b in baseline["entries"].items():
      parts = []
      for label in ("cold", "warm"):
        v, w = _ttfr(rows.get(name, {}), label), _ttfr(b, label)
        if v is not None and w:
          parts.append(f"{label} {v:.2f} s vs {w:.2f} s ({v / w:.2f}x)")
      print(f"  {name:16s} " + ", ".join(parts))
  print(f"load average {out['load_average_start']} -> {out['load_average_end']}")


if __name__ == "__main__":
  main()
