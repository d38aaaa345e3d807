"""Are the identification's standard errors honest? Coverage and bias over many known objects.

Makes N logs with known parameters (Table I boxes, Box 1-4 at random, mu_d
uniform in [0.2, 0.5], on their 4 corners: the box geom), 10 pokes each,
2 mm / 0.01 rad pose noise, 10% missed and 10% corrupted rows, in C MuJoCo
(`synthetic_logs(engine="mujoco")`, dt 1e-4 s, 2 ms pushes fitted with their
1 ms contact delay), and fits each with `identify_batch` twice: mu_d alone
(the support known) and mu_d with the support spread. Per fit: median
|relative error|, mean error (bias) in percent and in standard errors, and
the share of 95% intervals (`Identification.interval`) holding the truth.

To tell where a bias comes from, the same objects are also fitted from
(a) the same MuJoCo pokes without noise, missed or corrupted rows (model
mismatch alone), and (b) logs made by the coupled model itself
(engine="model", the estimator alone, no model mismatch).

  python experiments/identify_calibration.py --out experiments/results
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
from provenance import provenance

NOISE = dict(noise_xy=0.002, noise_theta=0.01, corrupt_frac=0.1, missed_frac=0.1)
CLEAN = dict(noise_xy=0.0, noise_theta=0.0, corrupt_frac=0.0, missed_frac=0.0)
MU_RANGE = (0.2, 0.5)
FITS = {"mu_d": ("mu_d",), "mu_d+support": ("mu_d", "support")}
# The targets.
TARGETS = {"median_abs_err": 0.01, "bias_in_se": 1.0, "coverage_95": 0.90}


def make_objects(n: int, rng, load_transfer=None):
  from jaxpoke import TABLE_I

  boxes = rng.integers(1, 5, n)
  mus = rng.uniform(*MU_RANGE, n)
  truths = [TABLE_I[f"box{b}"].replace(mu_d=np.float32(mu)) for b, mu in zip(boxes, mus)]
  guesses = [TABLE_I[f"box{b}"].replace(mu_d=np.float32(0.3)) for b in boxes]
  if load_transfer is not None:
    guesses = [g.replace(load_transfer=np.float32(load_transfer)) for g in guesses]
  return truths, guesses, mus, boxes


def make_logs(truths, n_pokes: int, seed: int, noise: dict, engine: str, timestep: float):
  from jaxpoke.synthetic import synthetic_logs

  if engine == "model":
    # One structure per box type: the coupled rollout is vmapped over objects of one structure.
    return [synthetic_logs([t], n_pokes, seed + i, **noise)[0] for i, t in enumerate(truths)]
  return [
    synthetic_logs([t], n_pokes, seed + i, engine="mujoco", mujoco_timestep=timestep, **noise)[0]
    for i, t in enumerate(truths)
  ]


def summarise(result, mus) -> dict:
  valid = np.asarray(result.valid)
  mu, se = np.asarray(result.mu_d, float), np.asarray(result.mu_d_se, float)
  low, high = result.interval("mu_d", 0.95)
  rel = mu / mus - 1
  z = (mu - mus) / se
  v = valid & np.isfinite(mu)
  out = {
    "n": int(len(mus)),
    "valid": int(v.sum()),
    "median_abs_err": float(np.median(np.abs(rel[v]))),
    "p90_abs_err": float(np.percentile(np.abs(rel[v]), 90)),
    "bias": float(np.mean(rel[v])),
    "bias_se_of_mean": float(np.std(rel[v]) / np.sqrt(v.sum())),
    "median_rel_se": float(np.median(se[v] / mu[v])),
    "bias_in_se": float(np.mean(z[v])),
    "z_sd": float(np.std(z[v])),
    "coverage_95": float(np.mean((low[v] <= mus[v]) & (mus[v] <= high[v]))),
    "coverage_normal_1.96se": float(np.mean(np.abs(z[v]) < 1.96)),
    "mu_d_rel_err": rel.tolist(),
    "z": z.tolist(),
    "reasons": sorted({r for r in result.reason if r}),
  }
  if np.any(np.isfinite(np.asarray(result.support_spread_se, float))):
    s = np.asarray(result.support_spread, float)
    out["support_bias"] = float(np.mean(s[v] - 1))
    out["support_median_abs_err"] = float(np.median(np.abs(s[v] - 1)))
  return out


def main():
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", default="experiments/results")
  p.add_argument("--n-logs", type=int, default=240)
  p.add_argument("--pokes", type=int, default=10)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--timestep", type=float, default=1e-4)
  p.add_argument("--model-error", type=float, nargs=2, default=None,
                 help="identify's model_error (default: its own default)")
  p.add_argument("--load-transfer", type=float, default=None,
                 help="the guesses' load_transfer (default: the boxes' own)")
  p.add_argument("--sources", nargs="+", default=["mujoco_noisy", "mujoco_clean", "model_noisy"])
  args = p.parse_args()

  from jaxpoke.identify import identify_batch
  from jaxpoke.sim.free_object import IMPULSE_DURATION

  rng = np.random.default_rng(args.seed)
  truths, guesses, mus, boxes = make_objects(args.n_logs, rng, args.load_transfer)
  t = time.perf_counter()
  recipes = {"mujoco_noisy": (NOISE, "mujoco"), "mujoco_clean": (CLEAN, "mujoco"),
             "model_noisy": (NOISE, "model")}
  sources = {
    k: make_logs(truths, args.pokes, args.seed + 1, *recipes[k], args.timestep) for k in args.sources
  }
  extra = {} if args.model_error is None else {"model_error": tuple(args.model_error)}
  make_s = time.perf_counter() - t
  print(f"{args.n_logs} objects x {args.pokes} pokes x {len(sources)} sources made in {make_s:.0f} s")
  # The model-made logs' pushes are impulsive; MuJoCo's last IMPULSE_DURATION.
  delays = {"mujoco_noisy": IMPULSE_DURATION / 2, "mujoco_clean": IMPULSE_DURATION / 2,
            "model_noisy": None}
  report = {"provenance": provenance(), "args": vars(args), "targets": TARGETS, "noise": NOISE,
            "log_making_s": make_s, "fits": {}}
  print("source        | fit          | valid | median |err| | bias [%] (+- se) | bias/SE | "
        "z sd | 95% coverage | 1.96 SE coverage")
  for source, logs in sources.items():
    for name, fit in FITS.items():
      t = time.perf_counter()
      # One structure per Table I box: a batch per box type.
      result_rows = {}
      for b in np.unique(boxes):
        idx = np.flatnonzero(boxes == b)
        r = identify_batch([guesses[i] for i in idx], [logs[i] for i in idx], fit=fit,
                           contact_delay=delays[source], **extra)
        for j, i in enumerate(idx):
          result_rows[i] = r[j]
      stacked = {f: [getattr(result_rows[i], f) for i in range(args.n_logs)]
                 for f in ("valid", "mu_d", "mu_d_se", "support_spread", "support_spread_se",
                           "dof", "reason")}
      res = _Stack(stacked)
      s = summarise(res, mus)
      s["fit_s"] = time.perf_counter() - t
      report["fits"][f"{source}/{name}"] = s
      print(f"{source:13} | {name:12} | {s['valid']:5} | {100 * s['median_abs_err']:12.2f}% | "
            f"{100 * s['bias']:+7.2f} (+-{100 * s['bias_se_of_mean']:.2f}) | "
            f"{s['bias_in_se']:+7.2f} | {s['z_sd']:4.2f} | {s['coverage_95']:12.3f} | "
            f"{s['coverage_normal_1.96se']:.3f}")
  os.makedirs(args.out, exist_ok=True)
  with open(os.path.join(args.out, "identify_calibration.json"), "w") as f:
    json.dump(report, f, indent=1)
  _plot(report, os.path.join(args.out, "identify_calibration.png"))
  print(f"wrote {args.out}/identify_calibration.json and .png")


class _Stack:
  """The few Identification fields `summarise` reads, stacked over objects of several batches."""

  def __init__(self, fields):
    for k, v in fields.items():
      setattr(self, k, tuple(v) if k == "reason" else np.asarray(v))

  def interval(self, name, level):
    from scipy.stats import t as student_t

    value, se = np.asarray(getattr(self, name), float), np.asarray(getattr(self, name + "_se"), float)
    q = student_t.ppf(0.5 + level / 2, np.maximum(self.dof.astype(float), 1.0))
    spread = np.exp(q * se / value)
    return value / spread, value * spread


def _plot(report, path):
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  keys = list(report["fits"])
  fig, axes = plt.subplots(1, 2, figsize=(12, 4))
  for k in keys:
    z = np.asarray(report["fits"][k]["z"], float)
    z = z[np.isfinite(z)]
    axes[0].hist(np.clip(z, -6, 6), bins=40, histtype="step", label=k, density=True)
  x = np.linspace(-6, 6, 200)
  axes[0].plot(x, np.exp(-x * x / 2) / np.sqrt(2 * np.pi), "k--", lw=1, label="N(0, 1)")
  axes[0].set_xlabel("(mu_d estimate - truth) / reported SE")
  axes[0].legend(fontsize=7)
  cov = [report["fits"][k]["coverage_95"] for k in keys]
  axes[1].barh(range(len(keys)), cov)
  axes[1].axvline(0.95, color="k", lw=1)
  axes[1].axvline(TARGETS["coverage_95"], color="r", lw=1, ls="--", label="target 0.90")
  axes[1].set_yticks(range(len(keys)), keys, fontsize=8)
  axes[1].set_xlim(0.5, 1.0)
  axes[1].set_xlabel("share of 95% intervals holding the true mu_d")
  axes[1].legend()
  fig.tight_layout()
  fig.savefig(path, dpi=120)


if __name__ == "__main__":
  main()
