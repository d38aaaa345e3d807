"""Benchmark of the poke planners: latency, throughput, accuracy, MuJoCo execution.

Everything runs in one process on one machine: the planners of
jaxpoke.planning (hybrid, cem, gradient, random search) and a plain JAX CEM
baseline (K = 3 fixed, 1024 samples x 30 iterations, energy model). Compile
time is reported apart from run time.

  .venv/bin/python experiments/bench_planning.py --out experiments/results --seed 0

--compare measures the default hybrid budget against GPU_BUDGET (and the
Gauss-Newton polish with jnp.linalg.solve or unrolled), single plans
interleaved problem by problem in one process, then plan_batch throughput
of both budgets; it writes bench_planning_compare.json:

  .venv/bin/python experiments/bench_planning.py --compare --out experiments/results

On a GPU the files are bench_planning_gpu.json / .png and bench_planning_compare_gpu.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke import TABLE_I, contour_point, impulse_from_angle, rollout, wrap_angle
from jaxpoke.planning import DEFAULT_BUDGETS, hybrid, plan, plan_batch
from jaxpoke.planning import problem as P
from jaxpoke.planning.hybrid import GPU_BUDGET
from provenance import describe, provenance

TRANSLATION_TOLERANCE = 1e-3  # [m]
ROTATION_TOLERANCE = 1e-2  # [rad]


def _name(stem: str, ext: str = ".json") -> str:
  """A GPU run keeps its own file beside the CPU one (bench_planning_gpu.json)."""
  return stem + ("" if jax.default_backend() == "cpu" else "_gpu") + ext


def _stats(times) -> dict:
  t = np.asarray(times) * 1e3
  return dict(p50_ms=float(np.median(t)), p95_ms=float(np.percentile(t, 95)),
              mean_ms=float(t.mean()), min_ms=float(t.min()), n=len(t))


def _accuracy(t, r) -> dict:
  t, r = np.asarray(t), np.asarray(r)
  ok = (t <= TRANSLATION_TOLERANCE) & (r <= ROTATION_TOLERANCE)
  return dict(success_rate=float(ok.mean()), translation_median_mm=float(np.median(t) * 1e3),
              translation_p95_mm=float(np.percentile(t, 95) * 1e3),
              rotation_median_rad=float(np.median(r)), rotation_p95_rad=float(np.percentile(r, 95)))


# --------------------------------------------------------------------------
# Baseline: a plain JAX CEM, K = 3 fixed, energy model, no constraints.


def plain_cem(obj, num_samples=1024, iterations=30, elite_frac=0.1, pokes=3):
  max_impulse = P.default_max_impulse(obj)
  cone = jnp.arctan(obj.mu_s)
  num_elites = int(num_samples * elite_frac)

  def cost(x, start, goal):
    point, normal = contour_point(obj, x[..., 0], P.DEFAULT_CORNER_MARGIN)
    impulse = impulse_from_angle(normal, max_impulse * x[..., 1], cone * x[..., 2])
    final = rollout(obj, start, point, impulse, "energy")[..., -1, :]
    return (jnp.linalg.norm(goal[:2] - final[..., :2], axis=-1)
            + 0.1 * jnp.abs(wrap_angle(goal[2] - final[..., 2])))

  lo, hi = jnp.array([0.0, 0.0, -1.0]), jnp.array([1.0, 1.0, 1.0])

  @jax.jit
  def solve(start, goal, key):
    def step(carry, key):
      mean, std = carry
      x = jnp.clip(mean + std * jax.random.normal(key, (num_samples, pokes, 3)), lo, hi)
      c = cost(x, start, goal)
      elites = x[jnp.argsort(c)[:num_elites]]
      return (elites.mean(0), elites.std(0) + 1e-3), c.min()
    init = (jnp.broadcast_to((lo + hi) / 2, (pokes, 3)), jnp.broadcast_to((hi - lo) / 2,
                                                                          (pokes, 3)))
    (mean, _), best = jax.lax.scan(step, init, jax.random.split(key, iterations))
    return mean, cost(mean, start, goal)

  return solve


# --------------------------------------------------------------------------


def single_plan_run(obj, starts, goals, method, model="fast", budget=None, max_pokes=4):
  t0 = time.perf_counter()
  jax.block_until_ready(plan(obj, starts[0], goals[0], max_pokes, method, model, budget=budget))
  compile_s = time.perf_counter() - t0
  times, plans = [], []
  for i, (s, g) in enumerate(zip(starts, goals)):
    t0 = time.perf_counter()
    p = jax.block_until_ready(plan(obj, s, g, max_pokes, method, model, key=jax.random.key(i),
                                   budget=budget))
    times.append(time.perf_counter() - t0)
    plans.append(p)
  t = [float(p.translation_error) for p in plans]
  r = [float(p.rotation_error) for p in plans]
  ks = np.bincount([int(p.k) for p in plans], minlength=max_pokes + 1)[1:].tolist()
  return dict(method=method, model=model, budget=budget, max_pokes=max_pokes,
              compile_s=compile_s, latency=_stats(times), predicted=_accuracy(t, r),
              pokes_histogram=ks), plans


def mujoco_run(obj, plans, goals, n):
  if n <= 0:
    return None
  try:
    from jaxpoke.sim import free_object
  except ImportError:
    return None
  out = {}
  for compensate in (True, False):
    t, r = [], []
    for p, g in zip(plans[:n], goals[:n]):
      poses = free_object.execute_plan(obj, p, compensate)
      t.append(float(np.linalg.norm(poses[-1, :2] - g[:2])))
      r.append(abs(float(wrap_angle(g[2] - poses[-1, 2]))))
    out["compensated" if compensate else "raw"] = dict(
        n=len(t), translation_median_mm=float(np.median(t) * 1e3),
        translation_p95_mm=float(np.percentile(t, 95) * 1e3),
        rotation_median_rad=float(np.median(r)), rotation_p95_rad=float(np.percentile(r, 95)))
  return out


def interleaved(obj, starts, goals) -> dict:
  """Latency of the default plan (hybrid, fast, K = 4) and of the baseline, call by call.

  Alternating the two makes them share whatever else the machine is doing,
  so their ratio holds on a busy machine where absolute times do not.
  """
  solve = plain_cem(obj)
  f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
  jax.block_until_ready(solve(f32(starts[0]), f32(goals[0]), jax.random.key(0)))
  jax.block_until_ready(plan(obj, starts[0], goals[0]))
  ours, base = [], []
  for i, (s, g) in enumerate(zip(starts, goals)):
    t0 = time.perf_counter()
    jax.block_until_ready(plan(obj, s, g, key=jax.random.key(i)))
    ours.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    jax.block_until_ready(solve(f32(s), f32(g), jax.random.key(i)))
    base.append(time.perf_counter() - t0)
  out = dict(hybrid_fast_k4=_stats(ours), plain_cem_baseline=_stats(base),
             ratio_p50=float(np.median(ours) / np.median(base)), load_average=os.getloadavg())
  print(f"interleaved: hybrid p50 {out['hybrid_fast_k4']['p50_ms']:.2f} p95 "
        f"{out['hybrid_fast_k4']['p95_ms']:.2f} ms; baseline p50 "
        f"{out['plain_cem_baseline']['p50_ms']:.2f} ms; ratio {out['ratio_p50']:.3f}", flush=True)
  return out


def _solver_plan(obj, budget, **options):
  """A hybrid planner for options plan() does not take: make_problem on the
  host, then the jitted solver (without plan()'s Plan assembly)."""
  solve = jax.jit(hybrid(**{**DEFAULT_BUDGETS["hybrid"], **budget}, **options).solve)
  return lambda start, goal, key: solve(P.make_problem(obj, start, goal), key)


def compare(obj, starts, goals, sizes, seed, result: dict, save) -> None:
  """Default budget against GPU_BUDGET in one process, into `result`
  (`save()` after each part, so a run cut short keeps what it measured).

  Single plans: every variant plans problem i before any plans problem
  i + 1, so they share whatever else the machine is doing. The plain CEM
  baseline runs alongside, as an anchor to runs of older code.
  """
  f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
  lu = lambda a, b: jnp.linalg.solve(a, b[..., None])[..., 0]  # noqa: E731
  baseline = plain_cem(obj)
  variants = {
      "plain_cem_baseline": lambda s, g, k: baseline(f32(s), f32(g), k),
      "plan_default": lambda s, g, k: plan(obj, s, g, key=k, budget=DEFAULT_BUDGETS["hybrid"]),
      "plan_gpu_budget": lambda s, g, k: plan(obj, s, g, key=k, budget=GPU_BUDGET),
      # Half the samples and candidates, one polish step more.
      "plan_gpu_budget_512x8x4": lambda s, g, k: plan(obj, s, g, key=k, budget=dict(
          GPU_BUDGET, num_samples=512, num_polished=8, polish_steps=4)),
      "solver_default": _solver_plan(obj, {}),
      "solver_default_lu": _solver_plan(obj, {}, linear_solve=lu),
      "solver_gpu_budget": _solver_plan(obj, GPU_BUDGET),
      "solver_gpu_budget_lu": _solver_plan(obj, GPU_BUDGET, linear_solve=lu),
      "solver_gpu_budget_unrolled": _solver_plan(obj, GPU_BUDGET, unroll=True),
  }
  compile_s = {}
  for name, run in variants.items():
    t0 = time.perf_counter()
    jax.block_until_ready(run(starts[0], goals[0], jax.random.key(0)))
    compile_s[name] = time.perf_counter() - t0
  times = {name: [] for name in variants}
  errors = {name: ([], []) for name in variants if name.startswith("plan_")}
  for i, (s, g) in enumerate(zip(starts, goals)):
    for name, run in variants.items():
      t0 = time.perf_counter()
      out = jax.block_until_ready(run(s, g, jax.random.key(i)))
      times[name].append(time.perf_counter() - t0)
      if name in errors:
        errors[name][0].append(float(out.translation_error))
        errors[name][1].append(float(out.rotation_error))
  build = []
  for s, g in zip(starts, goals):
    t0 = time.perf_counter()
    P.make_problem(obj, s, g)
    build.append(time.perf_counter() - t0)
  single = {name: dict(compile_s=compile_s[name], latency=_stats(times[name]),
                       ratio_p50_to_plan_default=float(np.median(times[name])
                                                       / np.median(times["plan_default"])))
            for name in variants}
  for name, (t, r) in errors.items():
    single[name]["predicted"] = _accuracy(t, r)
  for name, entry in single.items():
    lat = entry["latency"]
    print(f"{name:>28} compile {entry['compile_s']:5.1f}s p50 {lat['p50_ms']:6.2f} p95 "
          f"{lat['p95_ms']:6.2f} ms  x{entry['ratio_p50_to_plan_default']:.3f}"
          + (f"  ok {entry['predicted']['success_rate']:.3f}" if "predicted" in entry else ""),
          flush=True)
  result.update(budgets=dict(default=DEFAULT_BUDGETS["hybrid"], gpu_budget=GPU_BUDGET),
                single=single, host_make_problem=_stats(build), batches=[])
  save()
  for size in sizes:
    bs, bg = P.random_problems(seed + 1, size, obj)
    for name, budget in (("default", None), ("gpu_budget", GPU_BUDGET)):
      try:
        t0 = time.perf_counter()
        jax.block_until_ready(plan_batch(obj, bs, bg, budget=budget))
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = jax.block_until_ready(plan_batch(obj, bs, bg, key=jax.random.key(1),
                                               budget=budget))
        run = time.perf_counter() - t0
      except Exception as e:  # out of device memory: keep the other sizes
        result["batches"].append(dict(batch=size, budget=name, error=str(e)[:500]))
        save()
        print(f"batch {size:>5} {name:>10}: failed: {str(e)[:200]}", flush=True)
        continue
      acc = _accuracy(np.asarray(out.translation_error), np.asarray(out.rotation_error))
      result["batches"].append(dict(batch=size, budget=name, first_call_s=first, run_s=run,
                                    plans_per_s=size / run, predicted=acc))
      save()
      print(f"batch {size:>5} {name:>10}: {size / run:9.1f} plans/s (first call {first:.1f}s)  ok "
            f"{acc['success_rate']:.3f}", flush=True)


def main():
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--out", default="experiments/results", help="output folder")
  parser.add_argument("--seed", type=int, default=0, help="problem and PRNG seed")
  parser.add_argument("--object", default="box1", help="TABLE_I preset")
  parser.add_argument("--problems", type=int, default=100, help="single-plan problems")
  parser.add_argument("--mujoco", type=int, default=40, help="plans executed in MuJoCo")
  parser.add_argument("--batches", default="256,4096", help="plan_batch sizes")
  parser.add_argument("--quick", action="store_true", help="fewer configurations")
  parser.add_argument("--interleaved-only", action="store_true",
                      help="only the interleaved hybrid-vs-baseline latency, added to the JSON")
  parser.add_argument("--compare", action="store_true",
                      help="only the default budget against GPU_BUDGET, in one process "
                      "(bench_planning_compare.json)")
  args = parser.parse_args()
  if args.compare:
    os.makedirs(args.out, exist_ok=True)
    obj = TABLE_I[args.object]
    starts, goals = P.random_problems(args.seed, args.problems, obj)
    result = dict(provenance=provenance(), machine=describe(), object=args.object,
                  seed=args.seed,
                  problems=dict(n=args.problems, max_distance_m=0.6, max_turn_rad=1.5))
    t0 = time.perf_counter()
    P.make_problem(obj, starts[0], goals[0], model="fast")  # builds the SlideTable
    result["slide_table_build_s"] = time.perf_counter() - t0

    def save():
      result["machine"]["load_average_at_end"] = os.getloadavg()
      with open(os.path.join(args.out, _name("bench_planning_compare")), "w") as f:
        json.dump(result, f, indent=1)

    compare(obj, starts, goals, [int(b) for b in args.batches.split(",") if b], args.seed,
            result, save)
    return
  if args.interleaved_only:
    obj = TABLE_I[args.object]
    starts, goals = P.random_problems(args.seed, args.problems, obj)
    path = os.path.join(args.out, _name("bench_planning"))
    result = (json.load(open(path)) if os.path.exists(path)
              else dict(provenance=provenance(), machine=describe()))
    # The file's provenance is its main run's; this part carries its own.
    result["interleaved"] = dict(interleaved(obj, starts, goals), provenance=provenance())
    with open(path, "w") as f:
      json.dump(result, f, indent=1)
    return
  os.makedirs(args.out, exist_ok=True)
  obj = TABLE_I[args.object]
  starts, goals = P.random_problems(args.seed, args.problems, obj)
  result = dict(provenance=provenance(), machine=describe(), object=args.object,
                seed=args.seed,
                problems=dict(n=args.problems, max_distance_m=0.6, max_turn_rad=1.5),
                tolerance=dict(translation_m=TRANSLATION_TOLERANCE,
                               rotation_rad=ROTATION_TOLERANCE), runs=[])
  t0 = time.perf_counter()
  P.make_problem(obj, starts[0], goals[0], model="fast")  # builds the SlideTable
  result["slide_table_build_s"] = time.perf_counter() - t0

  def record(entry):
    result["runs"].append(entry)
    lat, acc = entry["latency"], entry["predicted"]
    mj = entry.get("mujoco") or {}
    mjc = mj.get("compensated", {})
    print(f"{entry['method']:>9} {entry['model']:>6} {str(entry['budget']):>60} "
          f"compile {entry['compile_s']:5.1f}s p50 {lat['p50_ms']:6.2f} p95 {lat['p95_ms']:6.2f} ms"
          f"  ok {acc['success_rate']:.3f}  med {acc['translation_median_mm']:.3f} mm"
          + (f"  mujoco {mjc['translation_median_mm']:.2f} mm {mjc['rotation_median_rad']:.4f} rad"
             if mjc else ""), flush=True)
    with open(os.path.join(args.out, _name("bench_planning")), "w") as f:
      json.dump(result, f, indent=1)

  # Baseline first.
  solve = plain_cem(obj)
  t1 = time.perf_counter()
  jax.block_until_ready(solve(jnp.asarray(starts[0], jnp.float32), jnp.asarray(goals[0],
                                                                                jnp.float32),
                              jax.random.key(0)))
  compile_s = time.perf_counter() - t1
  times, costs = [], []
  for i, (s, g) in enumerate(zip(starts, goals)):
    t1 = time.perf_counter()
    _, c = jax.block_until_ready(solve(jnp.asarray(s, jnp.float32), jnp.asarray(g, jnp.float32),
                                       jax.random.key(i)))
    times.append(time.perf_counter() - t1)
    costs.append(float(c))
  baseline = dict(method="plain_cem_baseline", model="energy",
                  budget=dict(num_samples=1024, iterations=30, pokes=3), compile_s=compile_s,
                  latency=_stats(times),
                  predicted=dict(success_rate=float(np.mean(np.asarray(costs) <= 1e-3)),
                                 cost_median=float(np.median(costs)),
                                 translation_median_mm=float("nan")),
                  note="K = 3 fixed, no workspace; success = weighted cost <= 1e-3")
  record(baseline)

  configs = [
      ("hybrid", "fast", None),
      ("hybrid", "energy", None),
      ("cem", "fast", None),
      ("gradient", "fast", None),
      ("random", "fast", None),
  ]
  if not args.quick:
    configs += [
        ("hybrid", "fast", dict(num_samples=16, iterations=2, num_polished=2, polish_steps=6)),
        ("hybrid", "fast", dict(num_samples=48, iterations=4, num_polished=8, polish_steps=14)),
        ("hybrid", "fast", dict(polish="adam", polish_steps=100)),
    ]
  for method, model, budget in configs:
    entry, plans = single_plan_run(obj, starts, goals, method, model, budget)
    if method == "hybrid" or model == "fast":
      entry["mujoco"] = mujoco_run(obj, plans, goals, args.mujoco if method == "hybrid"
                                   else args.mujoco // 4)
    entry["latency_ratio_to_baseline_p50"] = entry["latency"]["p50_ms"] / baseline["latency"][
        "p50_ms"]
    record(entry)

  result["batches"] = []
  for size in [int(b) for b in args.batches.split(",") if b]:
    bs, bg = P.random_problems(args.seed + 1, size, obj)
    t1 = time.perf_counter()
    jax.block_until_ready(plan_batch(obj, bs, bg))
    compile_and_run = time.perf_counter() - t1
    t1 = time.perf_counter()
    out = jax.block_until_ready(plan_batch(obj, bs, bg, key=jax.random.key(1)))
    run = time.perf_counter() - t1
    acc = _accuracy(np.asarray(out.translation_error), np.asarray(out.rotation_error))
    entry = dict(batch=size, first_call_s=compile_and_run, run_s=run, plans_per_s=size / run,
                 predicted=acc)
    result["batches"].append(entry)
    print(f"batch {size}: {size / run:.1f} plans/s (first call {compile_and_run:.1f}s)  ok "
          f"{acc['success_rate']:.3f}", flush=True)
    with open(os.path.join(args.out, _name("bench_planning")), "w") as f:
      json.dump(result, f, indent=1)
  result["interleaved"] = interleaved(obj, starts, goals)
  result["machine"]["load_average_at_end"] = os.getloadavg()
  with open(os.path.join(args.out, _name("bench_planning")), "w") as f:
    json.dump(result, f, indent=1)
  _figure(obj, args, starts, goals)


def _figure(obj, args, starts, goals):
  from jaxpoke.planning.plot import plot_plan
  from jaxpoke.workspace import AnnulusSector
  p = plan(obj, starts[1], goals[1])
  executed = None
  try:
    from jaxpoke.sim import free_object
    executed = free_object.execute_plan(obj, p, True)
  except ImportError:
    pass
  plot_plan(obj, p, goals[1], os.path.join(args.out, _name("bench_planning", ".png")),
            workspace=AnnulusSector(), executed=executed)


if __name__ == "__main__":
  main()
