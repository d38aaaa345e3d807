"""Benchmark: batched friction identification of many objects from synthetic logs.

Identifies mu_d and the support spread of N objects (Box 1 with random
mu_d in [0.2, 0.5] and spread in [0.8, 1.1]) from K pokes each, 2 mm /
0.01 rad pose noise, 10% corrupted and 10% missed rows, in one batched call
(`jaxpoke.identify.identify_batch`). Reports compile and run time apart, the
paper's eq. (32) closed form on the same logs as a baseline, accuracy against
the number of pokes and the noise level, and a MuJoCo-made subset.

Speed options measured side by side: the default coupled integrator
(step 0.2, 4 + 2 LM iterations) and the fast setting (step 0.4, 3 + 1).

  python experiments/bench_identify.py --out experiments/results

Writes bench_identify.json and .png (bench_identify_gpu.* on a GPU).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import time

import numpy as np
from provenance import provenance


def _truths(n, seed):
  from jaxpoke import TABLE_I
  base = TABLE_I["box1"]
  rng = np.random.default_rng(seed)
  mu, spread = rng.uniform(0.2, 0.5, n), rng.uniform(0.8, 1.1, n)
  return [base.replace(mu_d=np.float32(m), support_points=base.support_points * np.float32(s))
          for m, s in zip(mu, spread)], mu, spread


def _errors(result, mu, spread):
  e_mu, e_s = np.abs(result.mu_d / mu - 1), np.abs(result.support_spread / spread - 1)
  return {"mu_d_median_rel_err": float(np.median(e_mu)), "mu_d_p90_rel_err": float(np.percentile(e_mu, 90)),
          "support_median_rel_err": float(np.median(e_s)),
          "support_p90_rel_err": float(np.percentile(e_s, 90)),
          "coverage_mu_2se": float(np.mean(np.abs(result.mu_d - mu) < 2 * result.mu_d_se)),
          "converged_frac": float(np.mean(result.converged))}


def main():
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", default="experiments/results")
  p.add_argument("--n-objects", type=int, default=10000)
  p.add_argument("--n-pokes", type=int, default=20)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--sweep-objects", type=int, default=300, help="objects per sweep cell")
  p.add_argument("--default-objects", type=int, default=1000,
                 help="objects timed with the default (slower) settings")
  # MuJoCo-made logs: experiments/identify_mujoco.py (48 boxes, 6 support
  # layouts). This subset keeps the box on its corners whatever the drawn
  # spread, so its support error is not meaningful; off by default.
  p.add_argument("--mujoco-objects", type=int, default=0)
  args = p.parse_args()

  from jaxpoke import TABLE_I
  from jaxpoke.identify import closed_form_estimates, identify_batch
  from jaxpoke.synthetic import synthetic_logs

  guess = TABLE_I["box1"]
  noise = dict(noise_xy=0.002, noise_theta=0.01, corrupt_frac=0.1, missed_frac=0.1)
  fast = dict(step=0.4, iterations=(3, 1))
  out = {"provenance": provenance(),
         "machine": {"host": socket.gethostname(), "cpu": platform.processor() or platform.machine(),
                     "cores": os.cpu_count(), "python": platform.python_version()},
         "args": vars(args)}
  import jax
  out["machine"]["jax"] = jax.__version__
  out["machine"]["backend"] = jax.default_backend()

  # Main run: N objects x K pokes, fast settings, one batched call.
  objs, mu, spread = _truths(args.n_objects, args.seed)
  t = time.perf_counter()
  logs = synthetic_logs(objs, args.n_pokes, args.seed + 1, **noise)
  make_s = time.perf_counter() - t
  result, timing = identify_batch([guess] * args.n_objects, logs, fit=("mu_d", "support"),
                                  return_timing=True, **fast)
  t = time.perf_counter()
  closed = np.array([closed_form_estimates(guess, log)["mu_d_median"] for log in logs])
  closed_s = time.perf_counter() - t
  main_run = {"n_objects": args.n_objects, "n_pokes": args.n_pokes, "settings": "fast (step 0.4, 3+1 LM)",
              "log_making_s": make_s, **timing, **_errors(result, mu, spread),
              "closed_form_eq32_s": closed_s,
              "closed_form_eq32_mu_median_rel_err": float(np.median(np.abs(closed / mu - 1))),
              "run_over_closed_form": timing["run_s"] / closed_s}
  out["main"] = main_run
  print(f"main: {args.n_objects} x {args.n_pokes}: compile {timing['compile_s']:.1f} s, run "
        f"{timing['run_s']:.1f} s; mu_d err {main_run['mu_d_median_rel_err']:.4f}, "
        f"s err {main_run['support_median_rel_err']:.4f}; eq. (32) {closed_s:.2f} s, err "
        f"{main_run['closed_form_eq32_mu_median_rel_err']:.4f}")

  # Default settings on a subset, for the rate.
  nd = min(args.default_objects, args.n_objects)
  res_d, tim_d = identify_batch([guess] * nd, logs[:nd], fit=("mu_d", "support"), return_timing=True)
  out["default_settings"] = {"n_objects": nd, "settings": "default (step 0.2, 4+2 LM)", **tim_d,
                             **_errors(res_d, mu[:nd], spread[:nd]),
                             "projected_run_s_for_main": tim_d["run_s"] * args.n_objects / nd}
  print(f"default settings, {nd} objects: run {tim_d['run_s']:.1f} s "
        f"(projected {out['default_settings']['projected_run_s_for_main']:.0f} s for {args.n_objects})")

  # Accuracy against pokes and noise (fast settings).
  ns = args.sweep_objects
  sweep = []
  for scale in (0.5, 1.0, 2.0):
    for k in (3, 5, 10, 20):
      objs_s, mu_s, sp_s = _truths(ns, args.seed + 100 + k)
      lg = synthetic_logs(objs_s, k, args.seed + 200 + k, noise_xy=0.002 * scale,
                          noise_theta=0.01 * scale, corrupt_frac=0.1, missed_frac=0.1)
      try:
        r = identify_batch([guess] * ns, lg, fit=("mu_d", "support"),
                           pose_noise=(0.002 * scale, 0.01 * scale), **fast)
        row = {"noise_scale": scale, "n_pokes": k, **_errors(r, mu_s, sp_s)}
      except ValueError as e:  # too few usable pokes for 2 parameters
        row = {"noise_scale": scale, "n_pokes": k, "error": str(e).splitlines()[0]}
      sweep.append(row)
      print(row)
  out["sweep"] = sweep

  # MuJoCo-made logs (C MuJoCo, slow: a small subset).
  if args.mujoco_objects:
    try:
      nm = args.mujoco_objects
      objs_m, mu_m, sp_m = _truths(nm, args.seed + 300)
      t = time.perf_counter()
      lg = synthetic_logs(objs_m, args.n_pokes, args.seed + 301, engine="mujoco",
                          mujoco_timestep=2e-4, **noise)
      mk = time.perf_counter() - t
      r = identify_batch([guess] * nm, lg, fit=("mu_d", "support"))
      out["mujoco"] = {"n_objects": nm, "n_pokes": args.n_pokes, "timestep": 2e-4,
                       "log_making_s": mk, **_errors(r, mu_m, sp_m),
                       "mu_d_rel_err": (r.mu_d / mu_m - 1).tolist(),
                       "support_rel_err": (r.support_spread / sp_m - 1).tolist()}
      print("mujoco:", {k: v for k, v in out["mujoco"].items() if not isinstance(v, list)})
    except NotImplementedError as e:
      out["mujoco"] = {"error": str(e)}

  os.makedirs(args.out, exist_ok=True)
  # A GPU run keeps its own file beside the CPU one.
  stem = "bench_identify" if out["machine"]["backend"] == "cpu" else "bench_identify_gpu"
  with open(os.path.join(args.out, stem + ".json"), "w") as f:
    json.dump(out, f, indent=1)
  _table_and_plot(sweep, os.path.join(args.out, stem + ".png"))


def _table_and_plot(sweep, png):
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  print("\nnoise x | pokes | mu_d median err | support median err | coverage")
  for r in sweep:
    if "error" in r:
      print(f"{r['noise_scale']:7} | {r['n_pokes']:5} | {r['error']}")
    else:
      print(f"{r['noise_scale']:7} | {r['n_pokes']:5} | {r['mu_d_median_rel_err']:15.4f} | "
            f"{r['support_median_rel_err']:18.4f} | {r['coverage_mu_2se']:.2f}")
  fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
  for scale in sorted({r["noise_scale"] for r in sweep}):
    rows = [r for r in sweep if r["noise_scale"] == scale and "error" not in r]
    k = [r["n_pokes"] for r in rows]
    axes[0].plot(k, [100 * r["mu_d_median_rel_err"] for r in rows], "o-", label=f"noise x{scale}")
    axes[1].plot(k, [100 * r["support_median_rel_err"] for r in rows], "o-", label=f"noise x{scale}")
  for ax, name in zip(axes, ("mu_d", "support spread")):
    ax.set_xlabel("pokes per object")
    ax.set_ylabel(f"{name} median error [%]")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
  axes[0].legend()
  fig.suptitle("Identification accuracy (2 mm / 0.01 rad x noise, 10% corrupted, 10% missed)")
  fig.tight_layout()
  fig.savefig(png, dpi=120)


if __name__ == "__main__":
  main()
