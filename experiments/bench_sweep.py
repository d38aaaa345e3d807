"""Sweep throughput: cases/s per task and model, compile time apart, per device count.

Runs the same random poke design (mu_d, mass, u, angle, impulse of Box 1)
with the energy, fast-coupled and coupled models, and a random planning
design (hybrid planner, fast model), through `jaxpoke.sweep.Evaluator` (the
sharded step, no disk), plus one end-to-end `run_sweep` (Parquet writes
included). With --devices 1,2,4,8 it runs each on that many local devices,
reports the scaling efficiency rate(N) / (N rate(1)) and checks that the
rows match the first device count (bit for bit for N >= 2 among themselves,
within rtol 1e-5 / atol 1e-6 against 1 device).

  python experiments/bench_sweep.py --out experiments/results
  JAX_NUM_CPU_DEVICES=4 python experiments/bench_sweep.py --devices 1,2,4   # CPU scaling
  python experiments/bench_sweep.py --devices 1,2,4,8                      # on 8 GPUs

Writes bench_sweep.json (CPU) or bench_sweep_gpu.json (any accelerator).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time

import jax
import numpy as np

from jaxpoke import sweep
from jaxpoke.sweep.runner import AUTO_BLOCK
from provenance import describe, provenance

RTOL, ATOL = 1e-5, 1e-6  # 1 device against N >= 2 (see jaxpoke.sweep.runner)


def poke_config(model: str, count: int, chunk: int) -> sweep.SweepConfig:
  return sweep.parse_config(dict(
      task="poke", model=model, chunk_size=chunk, object={"preset": "box1"},
      design=dict(kind="random", count=count, seed=0, axes=dict(
          mu_d={"low": 0.1, "high": 0.6}, mass={"low": 0.1, "high": 1.5, "log": True},
          u={"low": 0.0, "high": 1.0}, angle={"low": -0.35, "high": 0.35},
          impulse={"low": 0.01, "high": 0.3}))))


def plan_config(count: int, chunk: int, method: str) -> sweep.SweepConfig:
  return sweep.parse_config(dict(
      task="plan", model="fast", chunk_size=chunk, object={"preset": "box1"},
      design=dict(kind="random", count=count, seed=0, axes=dict(
          mu_d={"low": 0.15, "high": 0.6}, gx={"low": 0.4, "high": 0.7},
          gy={"low": -0.2, "high": 0.2}, gtheta={"low": -1.0, "high": 1.0})),
      fixed=dict(x0=0.5), plan=dict(method=method, max_pokes=4)))


def measure(cfg: sweep.SweepConfig, devices, repeats: int) -> tuple[dict, dict]:
  """(timings, rows of every chunk) of cfg on `devices`."""
  begin = time.perf_counter()
  ev = sweep.Evaluator(cfg, devices)
  setup_s = time.perf_counter() - begin  # constants (the fast model's table) to the devices
  compile_s = ev.compile()
  rows = ev.evaluate(0)  # warm-up: first execution
  runs = []
  for _ in range(repeats):
    start = time.perf_counter()
    pending = [ev.dispatch(c) for c in range(cfg.num_chunks)]
    parts = [ev.fetch(c, p) for c, p in enumerate(pending)]
    runs.append(time.perf_counter() - start)
  rows = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
  run_s = float(np.median(runs))
  return dict(cases=cfg.num_cases, chunk_size=cfg.chunk_size, block_size=ev.block,
              devices=len(ev.devices), setup_s=setup_s, compile_s=compile_s, run_s=run_s,
              cases_per_s=cfg.num_cases / run_s), rows


def compare(a: dict, b: dict) -> dict:
  identical = all(np.array_equal(a[k], b[k]) for k in a)
  diff = max(float(np.max(np.abs(a[k].astype(float) - b[k].astype(float)))) for k in a)
  close = all(np.allclose(a[k], b[k], rtol=RTOL, atol=ATOL) for k in a)
  return dict(identical=identical, max_abs_diff=diff, within_tolerance=close)


def main() -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--out", default="experiments/results")
  parser.add_argument("--devices", default=None,
                      help="comma-separated device counts, e.g. 1,2,4 (default: all local)")
  parser.add_argument("--scale", type=float, default=1.0, help="multiply every case count")
  parser.add_argument("--repeats", type=int, default=3)
  parser.add_argument("--plan-method", default="hybrid",
                      help="planner method (hybrid: the default planner; none: skip planning)")
  parser.add_argument("--name", default=None, help="output file stem (default by backend)")
  args = parser.parse_args()

  local = jax.local_devices()
  counts = [len(local)] if args.devices is None else [int(x) for x in args.devices.split(",")]
  if any(not 1 <= n <= len(local) for n in counts):
    raise SystemExit(f"--devices: each count must be in 1..{len(local)}, got {counts}")
  gpu = jax.default_backend() != "cpu"
  blocks = AUTO_BLOCK["gpu" if gpu else "cpu"]

  def sizes(task, cases, chunk):
    # A chunk is a whole number of steps on the most devices (no padded
    # steps to skew the scaling), and on a GPU at least 4 chunks of 2 steps.
    step = blocks[task] * max(counts)
    chunk = -(-int(chunk * args.scale) // step) * step
    cases = int(cases * args.scale)
    if gpu:
      chunk = max(chunk, 2 * step)
      cases = max(cases, 4 * chunk)
    return max(cases, 1), chunk

  configs = {
      "energy": poke_config("energy", *sizes("poke", 1 << 18, 1 << 16)),
      "fast": poke_config("fast", *sizes("poke", 1 << 16, 1 << 14)),
      "coupled": poke_config("coupled", *sizes("poke", 1 << 13, 1 << 12)),
  }
  if args.plan_method != "none":
    configs["plan_" + args.plan_method] = plan_config(*sizes("plan", 64, 32), args.plan_method)

  results = dict(provenance=provenance(), machine=describe(),
                 command=" ".join(["python"] + os.sys.argv), device_counts=counts, tasks={})
  stem = args.name or ("bench_sweep_gpu" if gpu else "bench_sweep")
  os.makedirs(args.out, exist_ok=True)
  path = os.path.join(args.out, stem + ".json")

  def save():  # after every measurement, so that a killed run keeps what it measured
    with open(path, "w") as f:
      json.dump(results, f, indent=1)

  for name, cfg in configs.items():
    entry = dict(task=cfg.task, model=cfg.model, per_devices={})
    reference = None
    base_rate = None
    for count in counts:
      timing, rows = measure(cfg, local[:count], args.repeats)
      if reference is None:
        reference, base_count, base_rate = rows, count, timing["cases_per_s"]
      else:
        timing["vs_first"] = compare(reference, rows)
      timing["scaling_efficiency"] = (timing["cases_per_s"] / (base_rate * count / base_count))
      entry["per_devices"][str(count)] = timing
      results["tasks"][name] = entry
      save()
      print(f"{name:14s} {count} device(s): {timing['cases_per_s']:12,.0f} cases/s  "
            f"compile {timing['compile_s']:6.1f} s  setup {timing['setup_s']:5.1f} s  "
            f"efficiency {timing['scaling_efficiency']:.2f}"
            + (f"  vs {base_count}: identical={timing['vs_first']['identical']} "
               f"max|diff|={timing['vs_first']['max_abs_diff']:.2g}" if "vs_first" in timing
               else ""), flush=True)
    results["tasks"][name] = entry

  # End to end: run_sweep with Parquet writes, all devices of the last count.
  cfg = configs["energy"]
  folder = tempfile.mkdtemp(prefix="bench_sweep_")
  try:
    status = sweep.run_sweep(cfg, folder, devices=local[:counts[-1]])
    size = sum(os.path.getsize(os.path.join(folder, "data", f))
               for f in os.listdir(os.path.join(folder, "data")))
  finally:
    shutil.rmtree(folder, ignore_errors=True)
  results["end_to_end_energy"] = dict(cases=cfg.num_cases, devices=counts[-1],
                                      compile_s=status.compile_seconds, run_s=status.run_seconds,
                                      cases_per_s=status.cases_per_second,
                                      parquet_bytes=size, bytes_per_case=size / cfg.num_cases)
  print(f"end to end (energy, Parquet): {status.cases_per_second:,.0f} cases/s, "
        f"{size / cfg.num_cases:.1f} bytes/case on disk", flush=True)
  save()
  print(f"wrote {path}")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
