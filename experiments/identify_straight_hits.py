"""Held-out prediction on straight-hit logs: `identify` against a d = k v^2 fit per object.

The logs are SYNTHETIC: C MuJoCo straight hits (`synthetic.straight_hit_logs`),
logged as a robot without a force sensor logs them (start and end positions
with 2 mm noise, no end heading, the tool's speed and the robot's directional
mass), 70% of the hits missed (the object moved 0-6 mm). Each of Box 1-4, with
its own mu_d and e_r, is hit --hits times per seed; each object's rows are
split in two halves at random (fixed seed), train and test.

- identify: `identify_batch(table, train)` (fit mu_d and e_r: tool speeds
  alone identify (1 + e_r)^2 / mu_d, the combination it reports), the 2 ms
  MuJoCo pushes fitted with their 1 ms contact delay; the fitted object
  predicts each test row's rest position (coupled model, as in the fit).
- k v^2: per object, d = k V^2 by least squares on the train rows that the
  identifier's missed-row rule keeps (the same rejection, no robust loss),
  V the logged tool speed.

Error: |predicted - observed| travel distance on the test rows, median and
p90, per object and pooled, on three sets of test rows: "kept" (the rows the
missed-row rule keeps, as one would on a real log), "hit" (the rows truly
hit, known only because the logs are synthetic) and "all".

  python experiments/identify_straight_hits.py --out experiments/results
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time

import numpy as np
from provenance import provenance

# Box k's true mu_d and e_r.
TRUTH = {"box1": (0.30, 0.30), "box2": (0.45, 0.20), "box3": (0.25, 0.40), "box4": (0.35, 0.30)}
GUESS_MU = 0.6  # every guess starts here, far from the truth
SUBSETS = ("kept", "hit", "all")
METHODS = ("identify", "kv2", "kv2_lambda")
PAD_ROWS = 512  # test rows of one object, at most


def make_logs(hits: int, seeds: list[int]):
  """object key 'boxK/sS' -> (its log, its true model)."""
  from jaxpoke import TABLE_I
  from jaxpoke.synthetic import straight_hit_logs

  out = {}
  for seed in seeds:
    names = list(TRUTH)
    truths = [TABLE_I[n].replace(mu_d=np.float32(TRUTH[n][0])) for n in names]
    keys = [f"{n}/s{seed}" for n in names]
    logs = straight_hit_logs(truths, hits, seed, missed_frac=0.7,
                             e_r=[TRUTH[n][1] for n in names], object_ids=keys)
    for k, lg in zip(keys, logs):
      out[k] = lg
  return out


def split(log, rng):
  """(train, test) row indices: a random half each."""
  order = rng.permutation(len(log))
  return np.sort(order[: len(log) // 2]), np.sort(order[len(log) // 2:])


def travel(log) -> np.ndarray:
  return np.linalg.norm(log.pose_after[:, :2] - log.pose_before[:, :2], axis=1)


@functools.lru_cache(maxsize=1)
def _rest_fn():
  """jit(fitted object, contact points, impulses, delay -> rest positions (N, 2)); one compile."""
  import jax

  from jaxpoke import friction
  from jaxpoke.impact import impulse_to_twist

  @jax.jit
  def rest(o, points, impulses, delay):
    twist = jax.vmap(lambda p, j: impulse_to_twist(o, p, j))(points, impulses)
    pose = jax.vmap(lambda v: friction.slide_coupled(o, v))(twist)
    # The contact delay as in identification.model._delayed (a straight slide: no turn).
    return pose[:, :2] - twist[:, :2] * delay

  return rest


def predict_travel(obj, e_r, log, delay: float) -> np.ndarray:
  """(N,) [m] travel of the log's tool-velocity rows as the fitted object predicts it."""
  import jax.numpy as jnp

  from jaxpoke.impact import delivered_impulse

  speed = np.linalg.norm(log.tool_velocity, axis=1)
  direction = log.tool_velocity / speed[:, None]
  impulse = direction * np.asarray(
    delivered_impulse(speed, float(obj.mass), log.directional_mass, e_r))[:, None]
  dtype = obj.mass.dtype
  # Padded to a fixed row count: one compiled program for every object.
  n = len(log)
  pad = lambda x: jnp.asarray(np.concatenate([x, np.tile(x[:1], (PAD_ROWS - n, 1))]), dtype)
  xy = _rest_fn()(obj, pad(log.contact_point), pad(impulse), jnp.asarray(delay, dtype))
  return np.linalg.norm(np.asarray(xy, float)[:n], axis=1)


def fit_k(distance, scale):
  """k of d = k scale by least squares."""
  return float(np.sum(distance * scale) / np.sum(scale**2))


def errors(pred: np.ndarray, observed: np.ndarray) -> dict:
  e = np.abs(pred - observed)
  if not e.size:
    return dict(n=0, median_mm=None, p90_mm=None, bias_mm=None)
  return dict(n=int(e.size), median_mm=1e3 * float(np.median(e)),
              p90_mm=1e3 * float(np.percentile(e, 90)),
              bias_mm=1e3 * float(np.median(pred - observed)))


def main():
  p = argparse.ArgumentParser(description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", default="experiments/results")
  # The hits of one log push the object on along one line (~0.5 m a hit): 30 stay
  # inside the logs' plausible 10 m; more seeds give more rows.
  p.add_argument("--hits", type=int, default=30, help="hits per object and seed")
  p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
  p.add_argument("--split-seed", type=int, default=0)
  args = p.parse_args()

  from jaxpoke import TABLE_I
  from jaxpoke.identification.flags import MissedRule, flag_log
  from jaxpoke.identify import DEFAULT_BOUNDS, identify_batch
  from jaxpoke.logs import concatenate
  from jaxpoke.sim.free_object import IMPULSE_DURATION

  delay = IMPULSE_DURATION / 2
  t = time.perf_counter()
  logs = make_logs(args.hits, args.seeds)
  make_s = time.perf_counter() - t
  rng = np.random.default_rng(args.split_seed)
  parts = {k: split(lg, rng) for k, lg in logs.items()}
  table = {k: TABLE_I[k.split("/")[0]].replace(mu_d=np.float32(GUESS_MU)) for k in logs}
  train = concatenate([logs[k].subset(parts[k][0]) for k in logs], meta={})
  t = time.perf_counter()
  fits = identify_batch(table, train, fit=("mu_d", "e_r"), contact_delay=delay)
  fit_s = time.perf_counter() - t
  print(f"{len(logs)} SYNTHETIC straight-hit logs x {args.hits} hits made in C MuJoCo in "
        f"{make_s:.0f} s; identify_batch on the train halves in {fit_s:.0f} s")

  rule = MissedRule()
  rows = {s: {key: [] for key in METHODS + ("observed", "object")} for s in SUBSETS}
  per_object = {}
  for k, lg in logs.items():
    tr, te = parts[k]
    fit = fits[k]
    train_log, test = lg.subset(tr), lg.subset(te)
    m = float(table[k].mass)
    d_train, d_test = travel(train_log), travel(test)
    v_train = np.linalg.norm(train_log.tool_velocity, axis=1)
    v_test = np.linalg.norm(test.tool_velocity, axis=1)
    # The CoM speed's share of the tool speed, lambda / (lambda + m) (eq. 15 without e_r).
    share_train = train_log.directional_mass / (train_log.directional_mass + m)
    share_test = test.directional_mass / (test.directional_mass + m)
    # The baselines' train rows: those the identifier did not flag missed (or unusable).
    keep = np.isin(np.asarray(fit.row_flags), ["", "outlier"])
    k_v2 = fit_k(d_train[keep], v_train[keep] ** 2)
    k_lam = fit_k(d_train[keep], (share_train[keep] * v_train[keep]) ** 2)
    e_r_pred = 0.0 if fit.combination is not None else float(fit.e_r)
    pred = {"identify": predict_travel(fit.obj, e_r_pred, test, delay),
            "kv2": k_v2 * v_test**2, "kv2_lambda": k_lam * (share_test * v_test) ** 2}
    truly_missed = np.isin(te, lg.meta["synthetic"]["missed_rows"])
    flags = flag_log(m, test, rule, DEFAULT_BOUNDS, DEFAULT_BOUNDS.e_r[0],
                     np.full(len(test), delay))
    masks = {"kept": flags.usable, "hit": ~truly_missed, "all": np.ones(len(te), bool)}
    name = k.split("/")[0]
    mu_true, e_true = TRUTH[name]
    per_object[k] = dict(
      valid=bool(fit.valid), reason=str(fit.reason), n_train=len(tr), n_test=len(te),
      n_train_fitted=int(fit.n_used), n_train_baseline=int(keep.sum()),
      train_missed_kept=int(np.sum(keep & np.isin(tr, lg.meta["synthetic"]["missed_rows"]))),
      combination=None if fit.combination is None else fit.combination.value,
      combination_se=None if fit.combination is None else fit.combination.se,
      combination_true=(1 + e_true) ** 2 / mu_true, k_v2=k_v2, k_v2_lambda=k_lam,
      test={s: {**{meth: errors(pred[meth][mk], d_test[mk]) for meth in METHODS},
                "kept_but_missed": int(np.sum(mk & truly_missed))}
            for s, mk in masks.items()},
    )
    for s, mk in masks.items():
      for meth in METHODS:
        rows[s][meth] += pred[meth][mk].tolist()
      rows[s]["observed"] += d_test[mk].tolist()
      rows[s]["object"] += [name] * int(mk.sum())

  summary = {}
  for s in SUBSETS:
    r = {key: np.asarray(v) for key, v in rows[s].items()}
    summary[s] = {"pooled": {meth: errors(r[meth], r["observed"]) for meth in METHODS}}
    for name in TRUTH:
      sel = r["object"] == name
      summary[s][name] = {meth: errors(r[meth][sel], r["observed"][sel]) for meth in METHODS}
  target = {s: all(v["identify"][q] <= v["kv2"][q] for v in summary[s].values() if v["kv2"]["n"]
                   for q in ("median_mm", "p90_mm"))
            for s in SUBSETS}

  print("test rows | object | n   | identify med / p90 [mm] | k V^2 med / p90 | "
        "k (lambda V / (lambda + m))^2 med / p90")
  for s in SUBSETS:
    for name, v in summary[s].items():
      cells = " | ".join(
        f"{v[meth]['median_mm']:7.1f} / {v[meth]['p90_mm']:6.1f}" if v[meth]["n"] else "    no rows    "
        for meth in METHODS)
      print(f"{s:9} | {name:6} | {v['identify']['n']:3d} | {cells}")
  print("identify no worse than k V^2 at the median and p90, per object and pooled: "
        + ", ".join(f"{s} {'yes' if ok else 'NO'}" for s, ok in target.items()))

  report = {
    "provenance": provenance(),
    "synthetic": ("These logs are SYNTHETIC (C MuJoCo straight hits made by "
                  "jaxpoke.synthetic.straight_hit_logs), not a robot's; a real robot log was not "
                  "available."),
    "args": vars(args),
    "truth": {k: dict(mu_d=m, e_r=e) for k, (m, e) in TRUTH.items()},
    "setup": dict(missed_frac=0.7, missed_travel_m=[0.0, 0.006], noise_xy_m=0.002,
                  end_heading="not logged", guess_mu_d=GUESS_MU, fit=["mu_d", "e_r"],
                  contact_delay_s=delay, split="a random half of each object's rows, train; "
                  "the other half, test", kv2="d = k V^2 (V the logged tool speed), least squares on "
                  "the train rows the identifier's missed-row rule keeps",
                  kv2_lambda="d = k (lambda V / (lambda + m))^2, the same rows: k V^2 told "
                  "the robot's directional mass lambda of each row (eq. 15)"),
    "test_subsets": {"kept": "test rows the missed-row rule keeps (what a real log allows)",
                     "hit": "test rows truly hit (known from the synthetic truth)",
                     "all": "every test row, missed ones included"},
    "identify_no_worse_than_kv2": target,
    "summary": summary,
    "objects": per_object,
    "log_making_s": make_s,
    "fit_s": fit_s,
    "rows": {s: {k: v for k, v in rows[s].items()} for s in SUBSETS},
  }
  os.makedirs(args.out, exist_ok=True)
  with open(os.path.join(args.out, "identify_straight_hits.json"), "w") as f:
    json.dump(report, f, indent=1)
  _plot(report, os.path.join(args.out, "identify_straight_hits.png"))
  print(f"wrote {args.out}/identify_straight_hits.json and .png")


def _plot(report, path):
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
  r = {k: np.asarray(v) for k, v in report["rows"]["kept"].items()}
  top = 1e3 * max(r[k].max() for k in ("observed",) + METHODS) * 1.05
  axes[0].plot([0, top], [0, top], "k-", lw=0.5)
  axes[0].scatter(1e3 * r["observed"], 1e3 * r["identify"], s=12, label="identify")
  axes[0].scatter(1e3 * r["observed"], 1e3 * r["kv2"], s=12, marker="x", label="d = k V^2")
  axes[0].scatter(1e3 * r["observed"], 1e3 * r["kv2_lambda"], s=12, marker="+",
                  label="d = k (lambda V / (lambda + m))^2")
  axes[0].set_xlabel("observed travel [mm]")
  axes[0].set_ylabel("predicted travel [mm]")
  axes[0].set_title("held-out rows the missed-row rule keeps (SYNTHETIC MuJoCo logs)", fontsize=9)
  axes[0].legend()
  names = list(report["summary"]["kept"])
  x = np.arange(len(names))
  labels = (("identify", "identify"), ("kv2", "k V^2"), ("kv2_lambda", "k (lambda V/(lambda+m))^2"))
  for j, (method, label) in enumerate(labels):
    for q, hatch in (("median_mm", None), ("p90_mm", "//")):
      vals = [report["summary"]["kept"][n][method][q] for n in names]
      axes[1].bar(x + (2 * j + (q == "p90_mm")) * 0.13 - 0.33, vals, 0.13, hatch=hatch,
                  color=f"C{j}", alpha=0.9 if q == "median_mm" else 0.5,
                  label=f"{label} {q.split('_')[0]}")
  axes[1].set_xticks(x, names)
  axes[1].set_ylabel("|predicted - observed| travel [mm]")
  axes[1].set_title("held-out error, kept rows: median (solid), p90 (hatched)", fontsize=9)
  axes[1].legend(fontsize=8)
  fig.tight_layout()
  fig.savefig(path, dpi=120)


if __name__ == "__main__":
  main()
