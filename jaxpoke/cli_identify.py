"""`jaxpoke identify LOG`: friction from a poke log (part of the CLI).

The object models come from, in this order: --objects TABLE (one model per
object_id of the log), --object (one model, a log of one object), or the
log itself when each object_id it names is a preset (box1, ...). A log
whose object is none of these is refused with the ids it holds.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time

import numpy as np

from jaxpoke.cli_args import input_file, npz_file, output_file, parse_floats, parse_object
from jaxpoke.cli_progress import Status, log as note
from jaxpoke.cli_status import STATUSES, InputError
from jaxpoke.identify import IdentificationError, identify, identify_batch
from jaxpoke.logs import LogError, load_log
from jaxpoke.objects import TABLE_I, PlanarObject, from_dict, load_object

_TABLE_EXAMPLE = '{"cup": "box1", "crate": "objects/crate.json"}'


def add_parser(sub) -> None:
  p = sub.add_parser("identify", help="identify friction (mu_d, support, e_r) from a poke log")
  p.add_argument("log", help="poke log, .csv or .npz (see jaxpoke.logs)")
  models = p.add_mutually_exclusive_group()
  models.add_argument("--object", default=None,
                      help="the object's nominal model (a log of one object): preset or JSON file "
                      "(mass, shape, support); default: the preset the log's object_id names")
  models.add_argument("--objects", default=None, metavar="TABLE",
                      help="object table for a log of several objects: a JSON file mapping "
                      f"object_id -> preset, object file or object spec (e.g. {_TABLE_EXAMPLE}; "
                      "paths relative to the table's folder), or a CSV with columns "
                      "object_id,object")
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


def _table_entry(value, folder: str, where: str) -> PlanarObject:
  """One model of an object table: a preset name, an object file or an inline spec."""
  if isinstance(value, dict):
    try:
      return from_dict(value)
    except (ValueError, TypeError) as e:
      raise InputError(f"{where}: {e}") from None
  if not isinstance(value, str) or not value:
    raise InputError(f"{where} must be a preset name ({', '.join(TABLE_I)}), an object file or "
                     f"an object spec, got {value!r}")
  if value in TABLE_I:
    return TABLE_I[value]
  path = value if os.path.isabs(value) else os.path.join(folder, value)
  if not os.path.exists(path):
    raise InputError(f"{where}: {value!r} is neither a preset ({', '.join(TABLE_I)}) nor an "
                     f"object file ({path}: no such file)")
  input_file(path, f"{where}: object file")
  try:
    return load_object(path)
  except (ValueError, TypeError, UnicodeDecodeError) as e:
    raise InputError(f"{where}: {e}") from None


def read_table(path: str) -> dict[str, PlanarObject]:
  """object_id -> model, from a JSON or CSV object table (see --objects)."""
  input_file(path, "object table")
  folder = os.path.dirname(os.path.abspath(path))
  try:
    with open(path, newline="") as f:
      if path.lower().endswith(".csv"):
        reader = csv.DictReader(f)
        if not reader.fieldnames or not {"object_id", "object"} <= set(reader.fieldnames):
          raise InputError(f"object table {path} needs the CSV columns object_id,object, got "
                           f"{reader.fieldnames}")
        entries = [(row["object_id"], row["object"]) for row in reader]
      else:
        spec = json.load(f)
        if not isinstance(spec, dict):
          raise InputError(f"object table {path} holds a JSON {type(spec).__name__}; it must "
                           f"map object_id -> model, e.g. {_TABLE_EXAMPLE}")
        entries = list(spec.items())
  except UnicodeDecodeError as e:
    raise InputError(f"object table {path} is not text: {e}") from None
  except json.JSONDecodeError as e:
    raise InputError(f"object table {path} is not valid JSON: {e}") from None
  table: dict[str, PlanarObject] = {}
  for object_id, value in entries:
    where = f"object table {path}, {object_id!r}"
    if object_id in table:
      raise InputError(f"{where} appears twice")
    table[object_id] = _table_entry(value, folder, where)
  if not table:
    raise InputError(f"object table {path} is empty")
  return table


def _models(args, ids: list[str]) -> tuple[dict[str, PlanarObject], str]:
  """object_id -> model for every object of the log, and where the models came from."""
  shown = ", ".join(repr(i) for i in ids[:6]) + (" ..." if len(ids) > 6 else "")
  if args.objects:
    table = read_table(args.objects)
    missing = [i for i in ids if i not in table]
    if missing:
      raise InputError(f"object table {args.objects} has no model for the log's object_id(s) "
                       f"{', '.join(repr(i) for i in missing[:6])}; it has "
                       f"{', '.join(repr(k) for k in list(table)[:6])}. Add them")
    extra = [k for k in table if k not in ids]
    if extra:
      note.info(f"object table entries not in this log (not fitted): {', '.join(extra[:6])}")
    return {i: table[i] for i in ids}, f"object table {args.objects}"
  if args.object:
    if len(ids) > 1:
      raise InputError(f"--object gives one model, but the log {args.log} holds {len(ids)} "
                       f"objects ({shown}); give one model per object_id with --objects "
                       f"TABLE.json, e.g. {_TABLE_EXAMPLE}")
    return {ids[0]: parse_object(args.object)}, f"--object {args.object}"
  unknown = [i for i in ids if i not in TABLE_I]
  if unknown:
    raise InputError(
      f"the log {args.log} names object_id(s) {', '.join(repr(i) for i in unknown[:6])}, which "
      f"{'is not a preset' if len(unknown) == 1 else 'are not presets'} ({', '.join(TABLE_I)}): "
      "give the model with --object PRESET|FILE.json (a log of one object) or --objects "
      f"TABLE.json mapping object_id -> preset or object file, e.g. {_TABLE_EXAMPLE}"
    )
  note.info(f"object model: the preset{'s' if len(ids) > 1 else ''} {shown} that the log's "
            "object_id names (override with --object or --objects)")
  return {i: TABLE_I[i] for i in ids}, "presets named by the log"


def _num(x):
  x = float(x)
  return None if math.isnan(x) else x


def _fields(est, n_rows: int) -> dict:
  """The JSON fields of one object's fit."""
  valid = bool(est.valid)
  combo = est.combination
  return dict(
    status="ok" if valid else "not_converged", n_rows=n_rows, n_used=int(est.n_used),
    missed_rows=[int(i) for i in np.flatnonzero(est.missed)],
    unusable_rows=[int(i) for i in np.flatnonzero(est.unusable)],
    outlier_rows=[int(i) for i in np.flatnonzero(est.outlier)],
    mu_d=_num(est.mu_d), mu_d_se=_num(est.mu_d_se),
    support_spread=_num(est.support_spread), support_spread_se=_num(est.support_spread_se),
    e_r=_num(est.e_r), e_r_se=_num(est.e_r_se),
    combination=None if combo is None else dict(name=combo.name, value=combo.value, se=combo.se),
    converged=bool(est.converged), valid=valid, reason=str(est.reason), message=str(est.message))


def _estimate_text(r: dict) -> str:
  """'mu_d 0.3012 +- 0.0040' (or the combination where only it is identified)."""
  if r["mu_d"] is not None:
    se = f" +- {r['mu_d_se']:.4f}" if r["mu_d_se"] is not None else ""
    return f"mu_d {r['mu_d']:.4f}{se}"
  if r["combination"] is not None:
    c = r["combination"]
    return f"{c['name']} {c['value']:.4g} +- {c['se']:.2g}"
  return "mu_d -"


def run(args) -> int:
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
  ids = list(dict.fromkeys(log.object_id.tolist()))
  models, source = _models(args, ids)
  options = dict(model=args.model, fit=tuple(args.fit.split(",")), e_r=args.e_r,
                 pose_noise=tuple(noise))
  if len(models) == 1 and not args.objects:
    return _run_one(args, log, ids[0], models[ids[0]], source, options)
  return _run_table(args, log, models, source, options)


def _run_one(args, log, object_id, obj, source, options) -> int:
  start = time.perf_counter()
  with Status(enabled=not args.quiet) as status:
    status.update(f"fitting {len(log)} pokes (a first fit in a process compiles the model)")
    try:
      est = identify(obj, log, **options)
    except (IdentificationError, ValueError) as e:
      raise InputError(str(e)) from None
  elapsed = time.perf_counter() - start
  fields = _fields(est, len(log))
  state = fields["status"]
  result = dict(status=state, log=args.log, object=object_id, object_model=source,
                model=args.model, **{k: v for k, v in fields.items() if k != "status"},
                seconds=elapsed)
  if args.plot:
    _plot([(object_id, est)], args.plot)
    result["plot"] = args.plot
  if args.json:
    print(json.dumps(result, indent=2))
    return STATUSES[state]
  print(f"{args.log}: {len(log)} pokes of {object_id!r}, {result['n_used']} used "
        f"({len(result['missed_rows'])} missed, {len(result['unusable_rows'])} unusable, "
        f"{len(result['outlier_rows'])} outliers), {args.model} model, {elapsed:.1f} s")
  for name in ("mu_d", "support_spread", "e_r"):
    value, se = result[name], result[name + "_se"]
    if value is not None:
      spread = f" +- {se:.4f}" if se is not None else ""
      print(f"  {name:15s} {value:.4f}{spread}")
  print(f"  {result['message']}")
  if not fields["valid"]:
    print(f"  NOT A RESULT: {est.reason}")
  return STATUSES[state]


def _run_table(args, log, models, source, options) -> int:
  parts = log.by_object()
  start = time.perf_counter()
  with Status(enabled=not args.quiet) as status:
    status.update(f"fitting {len(log)} pokes of {len(models)} objects (a first fit in a process "
                  "compiles the model)")
    try:
      found = identify_batch(models, log, **options)
    except (IdentificationError, ValueError) as e:
      raise InputError(str(e)) from None
  elapsed = time.perf_counter() - start
  objects = {k: _fields(est, len(parts[k])) for k, est in found.items()}
  n_valid = sum(r["valid"] for r in objects.values())
  state = "ok" if n_valid == len(objects) else "not_converged"
  result = dict(status=state, log=args.log, object_model=source, model=args.model,
                n_rows=len(log), n_objects=len(objects), n_valid=n_valid, objects=objects,
                seconds=elapsed)
  if args.plot:
    _plot(list(found.items()), args.plot)
    result["plot"] = args.plot
  if args.json:
    print(json.dumps(result, indent=2))
    return STATUSES[state]
  print(f"{args.log}: {len(log)} pokes of {len(objects)} objects, {n_valid} valid, "
        f"{args.model} model, {elapsed:.1f} s")
  width = max(len(k) for k in objects)
  for k, r in objects.items():
    verdict = "valid" if r["valid"] else f"NOT A RESULT: {r['reason']}"
    print(f"  {k:{width}s}  {_estimate_text(r):32s} {r['n_used']:3d} of {r['n_rows']} rows "
          f"used, {len(r['missed_rows'])} missed, {len(r['outlier_rows'])} outliers; {verdict}")
  return STATUSES[state]


def _plot(fits, path: str) -> None:
  """Residual bars of every row, the objects one after another."""
  # matplotlib loads only for --plot.
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, axes = plt.subplots(2, 1, figsize=(7 + 0.5 * (len(fits) - 1), 5), sharex=True)
  offset = 0
  for name, est in fits:
    res = np.asarray(est.residuals)
    rows = offset + np.arange(len(res))
    color = np.where(est.outlier, "tab:red", np.where(est.missed, "tab:gray", "tab:blue"))
    for ax, values in ((axes[0], np.hypot(res[:, 0], res[:, 1]) * 1e3),
                       (axes[1], np.abs(res[:, 2]))):
      ax.bar(rows, values, color=color)
    if len(fits) > 1:
      for ax in axes:
        ax.axvline(offset - 0.5, color="k", lw=0.5)
      axes[0].annotate(name, (offset, 1.0), xycoords=("data", "axes fraction"), va="top",
                       fontsize=8)
    offset += len(res)
  axes[0].set_ylabel("translation [mm]")
  axes[1].set_ylabel("rotation [rad]")
  axes[0].set_title("residuals per poke (red: outlier, grey: missed)")
  axes[1].set_xlabel("poke")
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)
