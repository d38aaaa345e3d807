"""MJX CEM refinement of analytic plans (issue 7, use (c)): latency and executed error.

For --problems random problems of one TABLE_I box: plan with
jaxpoke.planning.plan (hybrid, fast model, K = 4), refine the plan with
jaxpoke.sim.mjx_refine at each --timesteps, by each of --methods (cem:
mjx_refiner, CEM on MJX rollouts; gn: mjx_gauss_newton, Gauss-Newton on
MJX's forward-mode Jacobian), and execute the analytic plan and every
refined plan in C MuJoCo twice:

- truth: free_object.execute_plan at 1e-4 s, the ground truth (analytic
  plan raw and with the friction loss compensated; the refined plans raw,
  since MJX already simulates friction during the poke's force);
- same_scene: C MuJoCo at the refinement's own timestep with a converged
  solver (free_object.object_mjcf(obj, dt)), the engine MJX reproduces.

Also the ground truth's own jitter: the analytic plan's truth execution
again with the impulses scaled by 1 + 1e-6 noise (MuJoCo's 4-corner
contact hops after each poke, so errors below this are noise).

Reports final translation and rotation errors to the goal, the refinement's
compile time and run time separately (one plan per call, as the issue's
target "MJX refinement of one plan <= 1 s on one H100" reads), and physics
steps/s. Writes <out>/bench_mjx_refine.json (CPU) or bench_mjx_refine_gpu.json.

  .venv/bin/python experiments/bench_mjx_refine.py --small   # 2-core CPU, minutes
  python experiments/bench_mjx_refine.py                     # a GPU
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import mujoco
import numpy as np
from provenance import describe, provenance
from mujoco import mjx

from jaxpoke import TABLE_I, wrap_angle
from jaxpoke.planning import make_problem, plan, random_problems
from jaxpoke.sim import free_object, mjx_refine, mjx_scene

JITTER = 1e-6  # relative impulse noise of the truth-jitter runs


def _errors(poses, goal):
  return (
    float(np.linalg.norm(poses[-1, :2] - goal[:2])),
    abs(float(wrap_angle(goal[2] - poses[-1, 2]))),
  )


def _summary(rows, key):
  t = np.array([r[key][0] for r in rows]) * 1e3
  r = np.array([r[key][1] for r in rows])
  return dict(
    translation_median_mm=float(np.median(t)),
    translation_mean_mm=float(t.mean()),
    translation_max_mm=float(t.max()),
    rotation_median_rad=float(np.median(r)),
    rotation_mean_rad=float(r.mean()),
    rotation_max_rad=float(r.max()),
  )


def run(args):
  obj = TABLE_I[args.object]
  starts, goals = random_problems(args.seed, args.problems, obj)
  rng = np.random.default_rng(args.seed)
  plans, problems = [], []
  t0 = time.perf_counter()
  for i, (s, g) in enumerate(zip(starts, goals)):
    plans.append(jax.block_until_ready(plan(obj, s, g, key=jax.random.key(args.seed + i))))
    problems.append(make_problem(obj, s, g))
  plan_s = time.perf_counter() - t0
  rows = []
  for p, g in zip(plans, goals):
    truth = free_object.execute_plan(obj, p)
    comp = free_object.execute_plan(obj, p, compensate=True)
    k = int(p.k)
    jitter = free_object.simulate_pokes(
      obj,
      np.asarray(p.poses[0]),
      np.asarray(p.points)[:k],
      np.asarray(p.impulses)[:k] * (1 + JITTER * rng.normal(size=(k, 2))),
    )
    rows.append(
      dict(
        k=k,
        model=(float(p.translation_error), float(p.rotation_error)),
        truth_analytic=_errors(truth, g),
        truth_analytic_compensated=_errors(comp, g),
        truth_jitter=(
          float(np.linalg.norm(jitter[-1, :2] - truth[-1, :2])),
          abs(float(jitter[-1, 2] - truth[-1, 2])),
        ),
      )
    )
  report = dict(
    object=args.object,
    seed=args.seed,
    problems=args.problems,
    planning_s=plan_s,
    budget=dict(
      num_samples=args.samples,
      num_elites=args.elites,
      iterations=args.iterations,
      gn_iterations=args.gn_iterations,
    ),
    by_timestep={},
  )
  keys = ["model", "truth_analytic", "truth_analytic_compensated", "truth_jitter"]
  report["analytic"] = {k: _summary(rows, k) for k in keys}
  print(
    f"{len(plans)} plans (k = {[r['k'] for r in rows]}) in {plan_s:.1f} s; analytic: "
    f"{report['analytic']}",
    flush=True,
  )

  # execute_plan's scene: the refined plans run from the same start as the analytic ones.
  truth_scene = free_object.object_mjcf(obj)
  for dt in args.timesteps:
    mj_model = mujoco.MjModel.from_xml_string(mjx_scene.free_object_mjcf(obj, dt))
    model = mjx.put_model(mj_model)
    same_scene = free_object.object_mjcf(obj, dt)
    report["by_timestep"][f"{dt:g}"] = {}
    for method in args.methods:
      if method == "cem":
        refiner = mjx_refine.mjx_refiner(mj_model, args.samples, args.elites, args.iterations)
      else:
        refiner = mjx_refine.mjx_gauss_newton(mj_model, args.gn_iterations)
      block = refine_all(
        args,
        refiner,
        model,
        plans,
        problems,
        goals,
        rows,
        truth_scene,
        same_scene,
        f"dt {dt:g} {method}",
      )
      if method == "cem":
        block["physics_steps_per_s"] = float(
          np.median(
            np.asarray(block["physics_steps_per_candidate"])
            * args.samples
            / np.asarray(block["run_s"])
          )
        )
      report["by_timestep"][f"{dt:g}"][method] = block
  return report


def refine_all(args, refiner, model, plans, problems, goals, rows, truth_scene, same_scene, tag):
  """Refines every plan, executes it in C MuJoCo; compile and run times apart."""
  times, steps, out = [], [], []
  compile_s = None
  for i, (p, pr, g) in enumerate(zip(plans, problems, goals)):
    key = jax.random.key(1000 + i)
    t0 = time.perf_counter()
    result = jax.block_until_ready(refiner.refine(model, pr, p, key))
    first = time.perf_counter() - t0
    if compile_s is None:
      # Compile once, then time the same call again.
      t0 = time.perf_counter()
      result = jax.block_until_ready(refiner.refine(model, pr, p, key))
      compile_s = first - (time.perf_counter() - t0)
      first = time.perf_counter() - t0
    times.append(first)
    steps.append(int(result.physics_steps))
    refined = result.plan
    row = dict(rows[i])
    row.update(
      mjx_analytic=(
        float(result.initial.translation_error),
        float(result.initial.rotation_error),
      ),
      mjx_refined=(float(refined.translation_error), float(refined.rotation_error)),
      truth_refined=_errors(mjx_refine.execute_plan_c(truth_scene, refined, p.poses[0]), g),
      same_analytic=_errors(mjx_refine.execute_plan_c(same_scene, p), g),
      same_refined=_errors(mjx_refine.execute_plan_c(same_scene, refined, p.poses[0]), g),
      rested=bool(result.rested),
      best_cost=np.asarray(result.best_cost).tolist(),
      run_s=first,
      physics_steps=steps[-1],
    )
    out.append(row)
    print(
      f"{tag} problem {i}: k {row['k']}, run {first:.2f} s, {steps[-1]} steps; "
      + ", ".join(
        f"{name} {1e3 * row[name][0]:.2f} mm {row[name][1]:.4f} rad"
        for name in (
          "mjx_analytic",
          "mjx_refined",
          "same_analytic",
          "same_refined",
          "truth_analytic",
          "truth_refined",
        )
      ),
      flush=True,
    )
  names = [
    "mjx_analytic",
    "mjx_refined",
    "same_analytic",
    "same_refined",
    "truth_analytic",
    "truth_analytic_compensated",
    "truth_refined",
    "truth_jitter",
  ]
  run_s = np.asarray(times)
  block = dict(
    compile_s=compile_s,
    run_p50_s=float(np.median(run_s)),
    run_max_s=float(run_s.max()),
    run_s=run_s.tolist(),
    physics_steps_per_candidate=steps,
    errors={n: _summary(out, n) for n in names},
    problems=out,
  )
  print(
    f"{tag}: compile {compile_s:.1f} s, run p50 {block['run_p50_s']:.2f} s, "
    f"max {block['run_max_s']:.2f} s",
    flush=True,
  )
  for n in names:
    e = block["errors"][n]
    print(
      f"  {n:28s} median {e['translation_median_mm']:6.2f} mm {e['rotation_median_rad']:.4f}"
      f" rad, mean {e['translation_mean_mm']:6.2f} mm {e['rotation_mean_rad']:.4f} rad"
    )
  return block


def main():
  parser = argparse.ArgumentParser(
    description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
  )
  parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("experiments/results"))
  parser.add_argument("--seed", type=int, default=0, help="problem and PRNG seed")
  parser.add_argument("--object", default="box1", help="TABLE_I box")
  parser.add_argument(
    "--small", action="store_true", help="CPU mode: 2 problems, 8 samples x 2 iterations, dt 2 ms"
  )
  parser.add_argument("--problems", type=int, default=None, help="default 8 (--small: 2)")
  parser.add_argument("--samples", type=int, default=None, help="CEM samples (64; --small 8)")
  parser.add_argument("--elites", type=int, default=None, help="CEM elites (8; --small 3)")
  parser.add_argument("--iterations", type=int, default=None, help="CEM iterations (4; --small 2)")
  parser.add_argument(
    "--methods",
    nargs="+",
    default=["cem", "gn"],
    choices=["cem", "gn"],
    help="cem: mjx_refiner; gn: mjx_gauss_newton (MJX's Jacobian)",
  )
  parser.add_argument("--gn-iterations", type=int, default=3, help="Gauss-Newton steps")
  parser.add_argument(
    "--timesteps",
    type=float,
    nargs="+",
    default=None,
    help="[s] MJX timesteps (2e-3 1e-3; --small 2e-3)",
  )
  args = parser.parse_args()
  small = dict(problems=2, samples=8, elites=3, iterations=2, timesteps=[2e-3])
  full = dict(problems=8, samples=64, elites=8, iterations=4, timesteps=[2e-3, 1e-3])
  for name, value in (small if args.small else full).items():
    if getattr(args, name) is None:
      setattr(args, name, value)
  args.out.mkdir(parents=True, exist_ok=True)
  info = describe(mujoco=mujoco.__version__)
  print(info, flush=True)
  report = dict(provenance=provenance(), machine=info, small=args.small, **run(args))
  name = "bench_mjx_refine.json" if info["backend"] == "cpu" else "bench_mjx_refine_gpu.json"
  path = args.out / name
  path.write_text(json.dumps(report, indent=1))
  print("wrote", path)


if __name__ == "__main__":
  main()
