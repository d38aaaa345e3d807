"""Writes docs/results.md from the canonical JSONs of experiments/results/.

    python experiments/make_results_doc.py

One section per result file: what it measures, the command, commit and
machine from its "provenance", and its key numbers, read from the file so
that the page cannot drift from the results. The ablations'
one-line answers close the page. A missing file, or a file without the keys
read here, stops it with the reason: rerun the script that writes the file
(experiments/run_all.sh) rather than edit the page.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import re
import statistics

ROOT = pathlib.Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"
ABLATIONS = ROOT / "experiments" / "ablations"


def num(x, digits: int = 3) -> str:
  """Significant digits, no exponent for the magnitudes these files hold."""
  if x is None:
    return "-"
  if isinstance(x, bool) or isinstance(x, int):
    return str(x)
  if isinstance(x, float) and math.isnan(x):
    return "nan"
  if x == 0:
    return "0"
  magnitude = math.floor(math.log10(abs(x)))
  if magnitude >= digits or magnitude < -4:
    return f"{x:.{digits - 1}e}" if magnitude < -4 else f"{x:,.0f}"
  return f"{x:.{max(digits - 1 - magnitude, 0)}f}"


def pct(x) -> str:
  return f"{100 * x:.1f}%" if abs(x) < 0.1 else f"{100 * x:.0f}%"


def table(header: list[str], rows: list[list]) -> list[str]:
  cell = lambda c: str(c).replace("|", "\\|")  # noqa: E731  (|x| inside a cell)
  out = ["| " + " | ".join(map(cell, header)) + " |", "|" + "---|" * len(header)]
  out += ["| " + " | ".join(map(cell, row)) + " |" for row in rows]
  return out


# --------------------------------------------------------------------------
# Key numbers of each file: (header, rows).


def accuracy(d):
  rows, total = [], dict(n=0, target=0, paper=0)
  for key, r in d["table"].items():
    n = r["n"]
    hit, paper = round(r["success_target"] * n), round(r["success_paper"] * n)
    total["n"] += n
    total["target"] += hit
    total["paper"] += paper
    rows.append([key, n, f"{hit} ({pct(r['success_target'])})", f"{paper}",
                 num(r["translation_median"] * 1e3, 2), num(r["translation_p90"] * 1e3, 2),
                 num(r["rotation_median"], 2), num(r["pokes_mean"]), num(r["plan_time_median"], 2),
                 r["violations"]])
  n = total["n"]
  rows.append(["**all**", n, f"**{total['target']} ({pct(total['target'] / n)})**",
               f"{total['paper']}", "", "", "", "", "", ""])
  return (["object/mode", "episodes", "within 5 mm / 0.02 rad", "within 0.05 m / 0.2 rad",
           "translation median [mm]", "p90 [mm]", "rotation median [rad]", "pokes (mean)",
           "plan time median [s]", "limit violations"], rows)


def timing(d):
  rows = []
  for key, r in d["table"].items():
    factors = sorted(e["real_time_factor"] for e in d["episodes"][key])
    p = lambda q: factors[min(int(q * len(factors)), len(factors) - 1)]  # noqa: E731
    rows.append([key, r["n"], pct(r["success_target"]), num(r["real_time_factor_median"]),
                 f"{num(p(0.1))}-{num(p(0.9))}", num(r["qp_tick_p50_us_median"]),
                 num(r["qp_tick_p99_us_median"]), num(r["plan_time_median"], 2)])
  return (["object/mode", "episodes", "within 5 mm / 0.02 rad", "real-time factor (median)",
           "p10-p90", "QP tick p50 [us] (median)", "QP tick p99 [us] (median)",
           "plan time median [s]"], rows)


def tracker(d):
  tick = lambda s: [num(s["tick"][p]) for p in ("p50", "p90", "p99")]  # noqa: E731
  e, replay = d["episode"], d["replay"]
  rows = [["episode (current tracker)", e["ticks"], *tick(e["stages_us"])]]
  for name, r in replay["trackers"].items():
    label = f"replay, {name}" + (f" ({replay['baseline_rev']})" if name == "baseline" else "")
    rows.append([label, replay["ticks"], *tick(r["stages_us"])])
  rows.append(["episode real-time factor", num(e["real_time_factor"]), "", "", ""])
  return (["", "ticks", "tick p50 [us]", "p90 [us]", "p99 [us]"], rows)


def planning(d):
  rows = []
  for r in d["runs"]:
    mj = (r.get("mujoco") or {}).get("compensated", {})
    rows.append([r["method"], r["model"], json.dumps(r["budget"]) if r["budget"] else "default",
                 num(r["compile_s"]), num(r["latency"]["p50_ms"]), num(r["latency"]["p95_ms"]),
                 pct(r["predicted"]["success_rate"]),
                 num(mj["translation_median_mm"]) if mj else "-"])
  for b in d["batches"]:
    rows.append([f"plan_batch {b['batch']}", "fast", "default", num(b["first_call_s"]),
                 f"{num(b['plans_per_s'])} plans/s", "", pct(b["predicted"]["success_rate"]), ""])
  i = d["interleaved"]
  rows.append(["interleaved, hybrid / baseline", "", "", "",
               f"{num(i['hybrid_fast_k4']['p50_ms'])} / {num(i['plain_cem_baseline']['p50_ms'])}",
               "", "", ""])
  return (["method", "model", "budget", "compile [s]", "p50 [ms]", "p95 [ms]",
           "within 1 mm / 0.01 rad (model)", "MuJoCo median [mm]"], rows)


def planning_compare(d):
  rows = [[name, num(r["latency"]["p50_ms"]), num(r["ratio_p50_to_plan_default"]),
           pct(r["predicted"]["success_rate"]) if "predicted" in r else "-"]
          for name, r in d["single"].items()]
  rows += [[f"plan_batch {b['batch']}, {b['budget']}", f"{num(b['plans_per_s'])} plans/s", "",
            pct(b["predicted"]["success_rate"])] for b in d["batches"]]
  return (["single plans / batches", "p50 [ms]", "p50 / plan_default",
           "within 1 mm / 0.01 rad (model)"], rows)


def restarts(d):
  rows = [[name, pct(s["reached"]), num(s["seconds_p50"]), num(s["seconds_mean"])]
          for name, s in d["summary"].items()]
  return ([f"restarts ({d['problems']} problems)", "reached", "p50 [s]", "mean [s]"], rows)


def model(d):
  acc = d["accuracy_vs_fine"]
  rows = [[name, r["batch"], num(r["per_s"]), num(r["compile_s"]),
           num(acc[name]["translation_p95_mm"]) if name in acc else "-"]
          for name, r in d["models"].items()]
  return (["model", "batch", "slides / s", "compile [s]",
           "translation p95 vs 4x finer [mm]"], rows)


def identify(d):
  rows = []
  for key in ("main", "default_settings"):
    r = d[key]
    rows.append([r["settings"], r["n_objects"], num(r["run_s"]), pct(r["mu_d_median_rel_err"]),
                 pct(r["support_median_rel_err"]), pct(r["coverage_mu_2se"]),
                 pct(r["converged_frac"])])
  return (["settings", "objects", "run [s]", "mu_d median error", "support median error",
           "mu_d within 2 s.e.", "converged"], rows)


def robot(d):
  rows = [[name.replace("feasibility_", ""), d[name]["n"], num(d[name]["p50_ms"]),
           num(d[name]["p95_ms"])]
          for name in ("feasibility_all", "feasibility_feasible", "feasibility_infeasible")]
  rows.append(["paper (feasibility check)", "", num(d["paper_feasibility_ms"]), ""])
  rows.append([f"feasible fraction {pct(d['feasible_fraction'])}; 1 cm workspace map "
               f"{num(d['workspace_map_1cm']['total_s'])} s", "", "", ""])
  return (["poke feasibility", "pokes", "p50 [ms]", "p95 [ms]"], rows)


def contour(d):
  rows = [[name, num(d[name]["first_call_s"]), num(d[name]["median_after_first_ms"]),
           num(d[name]["total_s"])] for name in ("padded_jit", "eager_baseline")]
  rows.append([f"eager / padded total: {num(d['ratio_total_eager_over_padded'])}x; "
               f"max difference {num(d['max_abs_difference_m'])} m", "", "", ""])
  return ([f"{d['calls']} trajectories", "first call [s]", "median after [ms]", "total [s]"],
          rows)


def sweep_bench(d):
  rows = [[task, count, num(r["cases_per_s"]), num(r["scaling_efficiency"], 2)]
          for task, e in d["tasks"].items() for count, r in e["per_devices"].items()]
  e = d["end_to_end_energy"]
  rows.append([f"end to end, energy ({e['cases']} cases to Parquet)", e["devices"],
               num(e["cases_per_s"]), ""])
  return (["task", "devices", "cases / s", "scaling efficiency"], rows)


def mjx(d):
  rows = [[f"batch {r['batch']} x {r['steps']} steps", num(r["compile_s"]), num(r["run_s"]),
           num(r["physics_steps_per_s"])] for r in d["throughput"]]
  return (["strike rollout", "compile [s]", "run [s]", "physics steps / s"], rows)


def mjx_gradient(d):
  s = d["summary"]
  rows = [[k, num(v) if not isinstance(v, dict) else
           ", ".join(f"{step}: {num(x)}" for step, x in v.items())] for k, v in s.items()]
  return ([f"{d['pokes']} pokes, dt {d['timestep']} s (relative errors, medians)", "value"],
          rows)


def mjx_refine(d):
  rows = []
  for dt, methods in d["by_timestep"].items():
    for name, r in methods.items():
      errors = r["errors"]
      rows.append([f"{name}, dt {dt} s", num(r["compile_s"]), num(r["run_p50_s"]),
                   num(errors["mjx_analytic"]["translation_median_mm"]),
                   num(errors["mjx_refined"]["translation_median_mm"])])
  return (["method", "compile [s]", "run p50 [s]", "MJX miss, analytic plan [mm]",
           "MJX miss, refined plan [mm]"], rows)


def workspace(d):
  keys = ("reachable_area_m2", "pokable_area_m2", "extension_area_m2", "max_slide_m",
          "median_directional_mass_kg", "time_total_s")
  return (["quantity", "value"], [[k, num(d[k])] for k in keys])


def restitution(d):
  rows = [[box, num(r["speed"]), num(r["e_r"]), num(r["directional_mass"]), num(r["impulse"]),
           num(r["contact_time"] * 1e3)]
          for box, rs in d.items() if box != "provenance" for r in rs if "error" not in r]
  return (["object", "tool speed [m/s]", "e_r", "directional mass [kg]", "impulse [N s]",
           "contact [ms]"], rows)


def identify_mujoco(d):
  rows = []
  for layout, r in d["part1"]["delay"]["noisy"]["layouts"].items():
    rows.append([layout, r["mu_d"]["n"], pct(r["mu_d"]["median"]), pct(r["support"]["median"]),
                 pct(r["converged"])])
  for name, r in d["part2"]["summary"].items():
    if "median" in r:  # e_r estimates from the robot's strikes
      rows.append([f"strikes: {name}", r["n"], f"e_r error {pct(r['median'])}", "", ""])
  return (["support layout (noisy logs) / e_r estimate", "objects or strikes",
           "mu_d median error", "support median error", "converged"], rows)


def model_vs_mujoco(d):
  rows = []
  for name, o in d["objects"].items():
    for m, s in o["stats"].items():
      rows.append([name, m, num(s["translation_median_mm"]), num(s["translation_p95_mm"]),
                   num(s["rotation_median_rad"]), num(s["rotation_p95_rad"])])
  return (["object", "model", "translation median [mm]", "p95 [mm]", "rotation median [rad]",
           "p95 [rad]"], rows)


def poke_misses(d):
  rows = [[key, t["pokes"], num(t["tool_speed_measured_over_planned"]["p50"]),
           num(t["impulse_tactile_over_planned"]["p50"]),
           num(t["travel_true_over_predicted"]["p50"]),
           f"{num(t['travel_true_over_predicted']['p10'])}-"
           f"{num(t['travel_true_over_predicted']['p90'])}",
           num(t["log_travel_on_log_impulse_slope"])] for key, t in d["tables"].items()]
  return (["table", "pokes", "tool speed / planned (p50)", "tactile / planned impulse (p50)",
           "travel / predicted (p50)", "p10-p90", "log travel on log impulse"], rows)


def rehearsal(d):
  iqr = lambda s: num(s["p75"] - s["p25"])  # noqa: E731
  rows = [[name, r["episodes"], pct(r["success_5mm_002rad"]), r["pokes_measured"],
           iqr(r["along_over_travel"]), iqr(r["across_over_travel"]), iqr(r["turn_miss_rad"])]
          for name, r in d["runs"].items()]
  return (["run", "episodes", "within 5 mm / 0.02 rad", "pokes", "IQR along / travel",
           "IQR across / travel", "IQR turn [rad]"], rows)


def repeated(d):
  ms = lambda s: f"{num(s['mean'])} +- {num(s['std'], 2)}"  # noqa: E731
  rows = [[name, ms(r["travel_over_planned"]), ms(r["tactile_over_planned"])]
          for name, r in d["runs"].items()]
  return ([f"{d['seeds']} noise seeds", "travel / planned", "tactile / planned impulse"], rows)


def sweep_reach(d):
  top = max(max(row) for row in d["distance_m"])
  return (["grid", "longest slide [m]", "max |coupled - closed form| / closed form"],
          [[f"{len(d['mu_d'])} mu_d x {len(d['impulse'])} impulses", num(top),
            num(d["max_relative_difference_to_closed_form"])]])


def sweep_rotation(d):
  return (["grid", "max |dtheta / J| [rad / (N s)]"],
          [[f"{len(d['u'])} contact points x {len(d['angle'])} angles", num(d["max_abs_gain"])]])


def twin(d):
  rows = [[name, num(s["median_m"] * 1e3), num(s["max_m"] * 1e3), num(s["median_rad"]),
           num(s["max_rad"])] for name, s in d["summary"].items()]
  return ([f"{d['object']}, episodes {d['episodes']}", "median [mm]", "max [mm]",
           "median [rad]", "max [rad]"], rows)


def mismatch(d):
  by_row = {}
  for key, rows in d["episodes"].items():
    by_row.setdefault(key.split("/")[-1], []).extend(rows)
  out = []
  for knowledge, rows in by_row.items():
    hit = sum(r["error_m"] <= 0.005 and r["error_rad"] <= 0.02 for r in rows)
    paper = sum(r["error_m"] <= 0.05 and r["error_rad"] <= 0.2 for r in rows)
    errors = []
    for name in ("mu_d_error", "mass_error", "tool_time_constant_error", "com_shift_error_mm"):
      after = []
      for k in (1, 2, 3):
        e = [r[name][k - 1] for r in rows
             if len(r.get(name, ())) >= k and r[name][k - 1] is not None and math.isfinite(r[name][k - 1])]
        shown = (lambda v: num(v, 2)) if name.endswith("_mm") else pct
        after.append(shown(statistics.median(e)) if e else "")
      errors.append(" / ".join(after) if any(after) else "not identified")
    out.append([knowledge, len(rows), f"{hit} ({pct(hit / len(rows))})", paper,
                num(statistics.mean(r["pokes"] for r in rows)),
                num(statistics.median(r["wall"] for r in rows), 3),
                sum(r["violations"] for r in rows), *errors])
  return (["belief", "episodes", "within 5 mm / 0.02 rad", "within 0.05 m / 0.2 rad",
           "pokes (mean)", "wall median [s]", "limit violations",
           "mu_d error after 1 / 2 / 3 pokes (median)",
           "mass error after 1 / 2 / 3 pokes (median)",
           "tool contact time constant error after 1 / 2 / 3 pokes (median)",
           "CoM error [mm] after 1 / 2 / 3 pokes (median)"], out)


def support_spread(d):
  rows = [[key, num(r["best_spread"]), num(r["miss_median_m"] * 1e3, 2),
           num(r["miss_p90_m"] * 1e3, 2), num(r["corners_miss_median_m"] * 1e3, 3),
           num(r["corners_miss_p90_m"] * 1e3, 3), num(r["slide_size_median_m"] * 1e3, 3)]
          for key, r in d["results"].items()]
  return (["box / support", "best spread", "miss median [mm]", "miss p90 [mm]",
           "corners' miss median [mm]", "corners' miss p90 [mm]", "slide median [mm]"], rows)


def compile_time(d):
  rows = []
  for name, e in d["entries"].items():
    cold, warm = e.get("cold") or {}, e.get("warm") or {}
    rows.append([name, num(cold.get("time_to_first_result_s"), 3),
                 num(warm.get("time_to_first_result_s"), 3),
                 num(cold.get("second_call_s"), 2), e.get("kernels", {}).get("kernels", "")
                 if isinstance(e.get("kernels"), dict) else e.get("kernels", "")])
  baseline = d.get("baseline")
  for name, e in (baseline or {}).get("entries", {}).items():
    cold, warm = e.get("cold") or {}, e.get("warm") or {}
    rows.append([f"{name} at {baseline['commit'][:7]} (same run)",
                 num(cold.get("time_to_first_result_s"), 3),
                 num(warm.get("time_to_first_result_s"), 3), num(cold.get("second_call_s"), 2), ""])
  for t in d["targets"]:
    rows.append([f"target: {t['target']}", num(t["value"], 3), f"limit {t['limit']} {t['unit']}",
                 "pass" if t["passed"] else "fail", ""])
  return (["entry", "cold: to first result [s]", "warm cache [s]", "second call [s]",
           "sequential kernels"], rows)


def calibration(d):
  rows = []
  for key, f in d["fits"].items():
    rows.append([key, f["n"], f["valid"], pct(f["median_abs_err"]), pct(f["bias"]),
                 num(f["bias_in_se"], 2), pct(f["coverage_95"])])
  return (["logs/parameter", "logs", "valid", "median abs error", "bias", "bias in SE",
           "95% coverage"], rows)


def straight_hits(d):
  rows = []
  for subset, per in d["summary"].items():
    for obj, methods in per.items():
      rows.append([subset, obj] + [f"{num(m['median_mm'], 2)} / {num(m['p90_mm'], 2)}"
                                   for m in (methods["identify"], methods["kv2"])])
  return (["test rows", "object", "identify: median / p90 [mm]", "d = k V^2: median / p90 [mm]"],
          rows)


# (file, title, what it measures, numbers)
SECTIONS = [
  ("accuracy_table_closed.json", "Closed-loop accuracy (Table I objects in MuJoCo)",
   "Poking episodes with camera and tactile feedback, 20 drawn start/goal problems per "
   "object; the true final error against the closed-loop target 5 mm / 0.02 rad and the "
   "paper's 0.05 m / 0.2 rad.", accuracy),
  ("accuracy_table_open.json", "Open-loop accuracy (same problems)",
   "The same problems executed open loop: one plan, no feedback.", accuracy),
  ("accuracy_table_closed_mismatch.json", "Closed loop in worlds the controller does not know",
   "The accuracy table's 120 problems (20 per Table I object), each in a world drawn around "
   "its object from the episode's seed: mu_d x U(0.7, 1.3), mass and inertia x U(0.85, 1.15), "
   "the tool contact's time constant x U(0.5, 1.5) of 0.02 s, the CoM up to 10 mm from the "
   "belief's (uniform over the disc) and, for a box, its corners, 6 feet or a 5 x 5 grid as "
   "its support. The controller's belief is the world's object and scene (perfect), the "
   "Table I object with a 0.02 s tool contact held fixed, its slide gain adapting (prior), or "
   "that belief with mu_d, mass, the tool contact, the support's spread (boxes) and the CoM "
   "identified through the twin from each poke and used from the next, with an approach "
   "planned where the belief cannot place a completing poke within the tolerance (online; "
   "its row is accuracy_table_closed_mismatch_online.json, below). Errors of the identified "
   "values are against the world's.", mismatch),
  ("accuracy_table_closed_mismatch_seed1.json",
   "Closed loop in worlds the controller does not know, a second seed",
   "As above, with seed 1: 5 problems per object and their own worlds; three runs, a row "
   "each, in one file (its rows_provenance names each run's command).", mismatch),
  ("accuracy_table_closed_mismatch_online.json",
   "Closed loop in worlds the controller does not know, the online row",
   "The first seed's online row: the same problems and worlds as the perfect and prior "
   "rows above, the belief identified online.", mismatch),
  ("support_spread_fit.json", "One support spread for another support layout",
   "The coupled model's slides of random twists on each box's 6-foot and 25-point supports "
   "against the same slides on its corners drawn in about the geometric centre (the twin "
   "calibration's support spread), at the best spread of a grid, and on the corners; miss = "
   "sqrt(dxy^2 + (gyration * dtheta)^2) of the rest pose.", support_spread),
  ("accuracy_table_closed_box1_timing.json", "Closed-loop timing (Box 1, one episode at a time)",
   "Real-time factor of the control loop and the QP tracker's tick, one episode at a time "
   "(--workers 1) so that the loop has a core to itself.", timing),
  ("bench_tracker.json", "QP tracker tick",
   "Tick time (model + build + solve) in a closed-loop episode, then its inputs replayed "
   "through the current tracker, OSQP every tick, and a baseline tracker, interleaved.",
   tracker),
  ("bench_planning.json", "Planners (CPU)",
   "Latency and model accuracy of each planner on 100 random problems, plain JAX CEM "
   "baseline first; plan_batch throughput; MuJoCo execution of the plans.", planning),
  ("bench_planning_gpu.json", "Planners (GPU)", "The same benchmark on a GPU.", planning),
  ("bench_planning_compare.json", "Planner budgets (CPU)",
   "The default hybrid budget against GPU_BUDGET and the Gauss-Newton solver variants, "
   "single plans interleaved in one process, then plan_batch.", planning_compare),
  ("bench_restarts.json", "Plan restarts",
   "How often the episode's planner reaches the closed-loop table's goals from their starts "
   "against its number of restarts.", restarts),
  ("bench_model.json", "Poke models (CPU)",
   "Throughput of the energy, fast (lookup) and coupled slide models, and their accuracy "
   "against a 4x finer integrator.", model),
  ("bench_model_gpu.json", "Poke models (GPU)", "The same on a GPU.", model),
  ("bench_identify.json", "Batched identification (CPU)",
   "mu_d and support spread of many objects identified from synthetic logs in one batched "
   "call.", identify),
  ("bench_identify_gpu.json", "Batched identification (GPU)", "The same on a GPU.", identify),
  ("identify_calibration.json", "Identification: are the standard errors calibrated?",
   "Synthetic logs with known parameters (C MuJoCo with noise, noiseless, and the model's own); "
   "how often the 95% interval holds the truth, and the bias in standard errors.", calibration),
  ("identify_straight_hits.json", "Identification on straight-hit logs, held out",
   "Synthetic C MuJoCo straight hits (70% missed, no end heading): held-out travel error of the "
   "identified model against a d = k V^2 fit per object on the same split.", straight_hits),
  ("identify_mujoco.json", "Identification on MuJoCo-made logs",
   "48 boxes over 6 support layouts poked in C MuJoCo, and e_r from robot strikes.",
   identify_mujoco),
  ("model_vs_mujoco.json", "Slide models against C MuJoCo",
   "Rest pose of free slides from random twists: each model against C MuJoCo at 1e-4 s.",
   model_vs_mujoco),
  ("bench_compile.json", "Time to first result and sequential kernels",
   "Each entry point in a fresh process: to its first result with an empty persistent "
   "compilation cache and with a warm one, its second call, and the sequential kernels of its "
   "compiled program (the GPU latency proxy), against the targets; CPU, a loaded machine (the "
   "load averages are in the file).", compile_time),
  ("bench_compile_mjx.json", "MJX programs: time to first result (CPU)",
   "The MJX programs the tests compile (the Panda strike, the CEM and Gauss-Newton "
   "refiners), each in a fresh process with an empty compilation cache and with a warm one, as "
   "above; the refiners' analytic plan is made in the set-up.", compile_time),
  ("bench_robot.json", "Robot: poke feasibility", "Time of one poke's feasibility check "
   "(IK, limits, Ruckig trajectory).", robot),
  ("bench_contour_distances.json", "Contour distances",
   "Padded, jitted distances to an object's contour against the eager baseline.", contour),
  ("bench_sweep.json", "Sharded sweeps (CPU)", "Sweep throughput against device count.",
   sweep_bench),
  ("bench_sweep_gpu.json", "Sharded sweeps (GPU)", "The same on a GPU.", sweep_bench),
  ("bench_mjx_gpu.json", "MJX strike rollout (GPU)",
   "The batched Panda strike in MJX: compile time and physics steps per second.", mjx),
  ("bench_mjx_gradient.json", "MJX gradients (CPU)",
   "d rest pose / d poke through MJX (autodiff, secants, finite differences) against C "
   "MuJoCo secants and the coupled model.", mjx_gradient),
  ("bench_mjx_refine.json", "MJX plan refinement (CPU)",
   "CEM and Gauss-Newton refinement of analytic plans in MJX.", mjx_refine),
  ("fig2_workspace.json", "Workspace (paper Fig. 2)",
   "Panda's reachable and pokable table area for a 0.9 kg object.", workspace),
  ("fig6_restitution.json", "Restitution (paper Fig. 6)",
   "e_r of robot strikes in MuJoCo against tool speed.", restitution),
  ("sweep_reach.json", "Sweep: reach", "Box 1's rest distance after one central poke against "
   "mu_d and impulse, with the energy closed form as a check.", sweep_reach),
  ("sweep_rotation_gain.json", "Sweep: rotation gain",
   "Turn per unit impulse against the contact point and the impulse angle.", sweep_rotation),
  ("poke_misses.json", "Why closed-loop pokes miss",
   "Per-poke ratios of the closed-loop table: measured tool speed, tactile impulse and true "
   "travel against the plan.", poke_misses),
  ("rehearsal_figure.json", "What rehearsals change",
   "Per-poke misses of Box 1 closed-loop runs without rehearsals, with the travel rescale, "
   "with the pose correction, and at the defaults.", rehearsal),
  ("repeated_poke.json", "One poke repeated",
   "The same poke under fresh camera noise: is the miss the poke's or the noise's?", repeated),
  ("twin_vs_real.json", "Rehearsal twin against the real scene",
   "Where the rehearsal twin lands against the real rest pose, from the true and the observed "
   "pose.", twin),
]


def machine_line(p: dict) -> str:
  m = p.get("machine")
  if not isinstance(m, dict):
    return "not recorded"
  parts = [str(m[k]) for k in ("cpu",) if m.get(k)]
  cores = m.get("cores") or m.get("cpu_count")
  if cores:
    parts.append(f"{cores} cores")
  device = m.get("device")
  if device and device != "cpu":
    parts.append(str(device))
  versions = p.get("versions") or {k: m[k] for k in ("python", "jax", "mujoco") if k in m}
  if versions:
    parts.append(", ".join(f"{k} {v}" for k, v in versions.items() if v))
  return "; ".join(parts)


def section(name: str, title: str, what: str, numbers) -> list[str]:
  d = json.loads((RESULTS / name).read_text())
  p = d.get("provenance")
  if not isinstance(p, dict) or "command" not in p or "commit" not in p:
    raise SystemExit(f"{name}: no provenance block; rerun the script that writes it")
  try:
    header, rows = numbers(d)
  except (KeyError, TypeError, IndexError) as error:
    raise SystemExit(f"{name}: lacks what this page reads ({error!r}); rerun its script")
  commit = p["commit"][:7] + (" (tree with changes)" if p.get("dirty") else "")
  how = p.get("command_source")
  lines = [f"## {title}", "", what, "",
           f"- file: `experiments/results/{name}`",
           f"- command: `{p['command']}`" + (f" ({how})" if how else ""),
           f"- commit: `{commit}`" + (", provenance stamped afterwards"
                                       if p.get("stamped_afterwards") else ""),
           f"- machine: {machine_line(p)}", ""]
  lines += table(header, rows)
  png = RESULTS / name.replace(".json", ".png")
  if png.exists():
    lines += ["", f"![{title}](../experiments/results/{png.name})"]
  return lines + [""]


def ablations() -> list[str]:
  lines = ["## Ablations", "",
           "Each folder of `experiments/ablations/` holds the runs, their commands and the "
           "answer:", ""]
  folders = sorted(f for f in ABLATIONS.iterdir() if f.is_dir())
  if not folders:
    raise SystemExit(f"{ABLATIONS}: no ablations")
  for folder in folders:
    text = (folder / "README.md").read_text()
    question = re.search(r"\*\*Question\.\*\* (.+)", text)
    answer = re.search(r"\*\*Answer\.\*\* (.+)", text)
    if not (question and answer):
      raise SystemExit(f"{folder}/README.md: needs a **Question.** and an **Answer.** line")
    # Links in the READMEs are relative to their folder.
    answer_text = re.sub(r"\]\(\.\./([^)]+)\)", r"](../experiments/ablations/\1)", answer[1])
    lines += [f"- [`{folder.name}`](../experiments/ablations/{folder.name}/): {question[1]} "
              f"{answer_text}"]
  return lines + [""]


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", type=pathlib.Path, default=ROOT / "docs" / "results.md")
  args = parser.parse_args()
  missing = [name for name, *_ in SECTIONS if not (RESULTS / name).exists()]
  if missing:
    raise SystemExit("missing in experiments/results/: " + ", ".join(missing)
                     + " (experiments/run_all.sh, experiments/gpu_benchmarks.sh write them)")
  lines = ["# Results", "",
           "Generated by `python experiments/make_results_doc.py` from the JSONs in "
           "`experiments/results/`; do not edit by hand. Each section names the command, commit "
           "and machine that produced its file; `bash experiments/run_all.sh` reruns them all.",
           ""]
  for name, title, what, numbers in SECTIONS:
    lines += section(name, title, what, numbers)
  lines += ablations()
  args.out.parent.mkdir(parents=True, exist_ok=True)
  args.out.write_text("\n".join(lines))
  print(f"wrote {args.out}")


if __name__ == "__main__":
  main()
