"""`jaxpoke identify LOG`: friction from a poke log (part of the CLI)."""

from __future__ import annotations

import json
import math
import time

import numpy as np

from jaxpoke.cli_args import npz_file, output_file, parse_floats, parse_object
from jaxpoke.cli_progress import Status
from jaxpoke.cli_status import STATUSES, InputError
from jaxpoke.identify import IdentificationError, identify
from jaxpoke.logs import LogError, load_log


def add_parser(sub) -> None:
  p = sub.add_parser("identify", help="identify friction (mu_d, support, e_r) from a poke log")
  p.add_argument("log", help="poke log, .csv or .npz (see jaxpoke.logs)")
  p.add_argument("--object", default="box1",
                 help="the object's nominal model: preset or JSON file (mass, shape, support)")
  p.add_argument("--fit", default="mu_d,support,e_r",
                 help="comma-separated parameters: mu_d, support, e_r, com_offset")
  p.add_argument("--model", default="coupled", choices=("coupled", "energy"))
  p.add_argument("--e-r", type=float, default=None,
                 help="restitution for tool-velocity rows when e_r is not fitted")
  p.add_argument("--noise", default="0.002,0.01",
                 help="pose noise std of the log's rest poses: metres,radians, both > 0")
  p.add_argument("--json", action="store_true", help="print JSON")
  p.add_argument("--plot", default=None, help="write a PNG of the per-poke residuals")
  p.set_defaults(run=run)


def run(args) -> int:
  obj = parse_object(args.object)
  noise = parse_floats(args.noise, 2, "noise")
  if not all(v > 0 for v in noise):
    # A zero noise weighs every residual infinitely: the fit cannot converge.
    raise InputError(f"--noise must be two standard deviations > 0 (metres,radians), got "
                     f"{args.noise!r}")
  if args.plot:
    output_file(args.plot, "--plot")
  npz_file(args.log, "poke log")
  try:
    log = load_log(args.log)
  except (LogError, ValueError, KeyError) as e:
    raise InputError(f"cannot read the poke log {args.log}: {e}") from None
  objects = sorted(set(log.object_id.tolist()))
  if len(objects) > 1:
    raise InputError(f"the log {args.log} holds {len(objects)} objects "
                     f"({', '.join(objects[:5])}); identify one at a time "
                     "(jaxpoke.logs.PokeLog.by_object) or use jaxpoke.identify.identify_batch")
  start = time.perf_counter()
  with Status(enabled=not args.quiet) as status:
    status.update(f"fitting {len(log)} pokes (a first fit in a process compiles the model)")
    try:
      est = identify(obj, log, model=args.model, fit=tuple(args.fit.split(",")), e_r=args.e_r,
                     pose_noise=tuple(noise))
    except (IdentificationError, ValueError) as e:
      raise InputError(str(e)) from None
  elapsed = time.perf_counter() - start

  def num(x):
    x = float(x)
    return None if math.isnan(x) else x

  valid = bool(est.valid)
  state = "ok" if valid else "not_converged"
  result = dict(
      status=state, log=args.log, object=objects[0], model=args.model, n_rows=len(log),
      n_used=int(est.n_used), missed_rows=[int(i) for i in est.missed.nonzero()[0]],
      unusable_rows=[int(i) for i in est.unusable.nonzero()[0]],
      outlier_rows=[int(i) for i in est.outlier.nonzero()[0]],
      mu_d=num(est.mu_d), mu_d_se=num(est.mu_d_se),
      support_spread=num(est.support_spread), support_spread_se=num(est.support_spread_se),
      e_r=num(est.e_r), e_r_se=num(est.e_r_se), converged=bool(est.converged), valid=valid,
      reason=str(est.reason), message=str(est.message), seconds=elapsed)
  if args.plot:
    _plot(est, args.plot)
    result["plot"] = args.plot
  if args.json:
    print(json.dumps(result, indent=2))
    return STATUSES[state]
  print(f"{args.log}: {len(log)} pokes of {objects[0]!r}, {result['n_used']} used "
        f"({len(result['missed_rows'])} missed, {len(result['unusable_rows'])} unusable, "
        f"{len(result['outlier_rows'])} outliers), {args.model} model, {elapsed:.1f} s")
  for name in ("mu_d", "support_spread", "e_r"):
    value, se = result[name], result[name + "_se"]
    if value is not None:
      spread = f" +- {se:.4f}" if se is not None else ""
      print(f"  {name:15s} {value:.4f}{spread}")
  print(f"  {result['message']}")
  if not valid:
    print(f"  NOT A RESULT: {est.reason}")
  return STATUSES[state]


def _plot(est, path: str) -> None:
  # matplotlib loads only for --plot.
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  res = np.asarray(est.residuals)
  rows = np.arange(len(res))
  fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
  for ax, values, label in ((axes[0], np.hypot(res[:, 0], res[:, 1]) * 1e3, "translation [mm]"),
                            (axes[1], np.abs(res[:, 2]), "rotation [rad]")):
    ax.bar(rows, values, color=np.where(est.outlier, "tab:red",
                                        np.where(est.missed, "tab:gray", "tab:blue")))
    ax.set_ylabel(label)
  axes[0].set_title("residuals per poke (red: outlier, grey: missed)")
  axes[1].set_xlabel("poke")
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)
