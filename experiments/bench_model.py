"""Throughput of the three friction models, compile time apart.

Beside them, in the same process, the yardstick of the issue: a plain JAX
4-point explicit-Euler scan of 400 steps (the coupled integrator's baseline)
and a plain closed form (the energy model's baseline); and for the fast model
the lookup it replaced (bicubic cells, 96 float32 a lookup), its own cells in
float32 and on a 3x refined grid, so that old and new are timed alike.

  python experiments/bench_model.py --out experiments/results
  python experiments/bench_model.py --out experiments/results --energy-batch 100000000 \
      --fast-batch 10000000 --coupled-batch 1000000  # on a GPU
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxpoke as jp
from jaxpoke import friction as F
from provenance import describe, provenance


def time_fn(fn, *args, repeats=5):
  """(compile seconds, median run seconds) of a jitted fn."""
  start = time.perf_counter()
  compiled = jax.jit(fn).lower(*args).compile()
  compile_s = time.perf_counter() - start
  jax.block_until_ready(compiled(*args))
  runs = []
  for _ in range(repeats):
    start = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    runs.append(time.perf_counter() - start)
  memory = None
  try:
    analysis = compiled.memory_analysis()
    memory = int(analysis.temp_size_in_bytes + analysis.argument_size_in_bytes +
                 analysis.output_size_in_bytes)
  except Exception:  # not every backend reports it
    pass
  return compile_s, float(np.median(runs)), memory


def yardstick_euler(obj, twist, steps=400):
  """The issue's baseline: 4 corner points, explicit Euler, fixed dt."""
  pts, w = obj.support_points, obj.support_weights
  mu_g = obj.mu_d * jp.GRAVITY
  k2 = obj.inertia / obj.mass
  speed0 = jnp.sqrt(jnp.sum(twist[:, :2]**2, -1) + k2 * twist[:, 2]**2)
  dt = (speed0 / mu_g * 1.5 / steps)[:, None]

  def step(state, _):
    pos, th, v, om = state
    c, s = jnp.cos(th), jnp.sin(th)
    ax = c[:, None] * pts[:, 0] - s[:, None] * pts[:, 1]
    ay = s[:, None] * pts[:, 0] + c[:, None] * pts[:, 1]
    ux = v[:, :1] - om[:, None] * ay
    uy = v[:, 1:] + om[:, None] * ax
    n = jnp.sqrt(ux * ux + uy * uy) + 1e-9
    fx, fy = -mu_g * w * ux / n, -mu_g * w * uy / n
    acc = jnp.stack([fx.sum(-1), fy.sum(-1)], -1)
    alpha = (ax * fy - ay * fx).sum(-1) / k2
    v_new = v + dt * acc
    # Stop instead of reversing (the usual Euler friction clamp).
    v_new = jnp.where(jnp.sum(v_new * v, -1, keepdims=True) < 0, 0.0, v_new)
    om_new = jnp.where(om * (om + dt[:, 0] * alpha) < 0, 0.0, om + dt[:, 0] * alpha)
    return (pos + dt * v, th + dt[:, 0] * om, v_new, om_new), None

  init = (jnp.zeros_like(twist[:, :2]), jnp.zeros_like(twist[:, 0]), twist[:, :2], twist[:, 2])
  (pos, th, _, _), _ = jax.lax.scan(step, init, None, length=steps)
  return jnp.concatenate([pos, th[:, None]], -1)


def plain_closed_form(twist, mu_d, inertia, torque):
  v = twist[:, :2]
  speed = jnp.sqrt(jnp.sum(v * v, -1, keepdims=True))
  return jnp.concatenate([v * speed / (2 * jp.GRAVITY * mu_d),
                          (inertia * twist[:, 2] * jnp.abs(twist[:, 2]) / (2 * torque))[:, None]],
                         -1)


def bicubic_cells(values):
  """The fast model's cells before: Catmull-Rom polynomials at two sigma levels."""
  n_lat, n_lon, n_sigma, _ = values.shape
  rows, cols = F._cell_stencil(n_lat, n_lon)
  m = jnp.asarray(F._CATMULL_ROM, values.dtype)
  poly = jnp.einsum("ia,jb,xyijsc->xysabc", m, m, values[rows, cols]).reshape(
      n_lat - 1, n_lon, n_sigma, 48)
  return jnp.concatenate([poly[:, :, :-1], poly[:, :, 1:]], -1)  # (..., 96)


def slide_fast_bicubic(obj, twist, table, coefficients):
  """F.slide_fast as it read bicubic cells: one 384-byte gather and Horner."""
  k = table.gyration
  moving, rho2, lat, lon, log_sigma = F._table_coordinates(obj, twist, k)
  n_b, n_p, n_s, _ = coefficients.shape
  lo, hi = table.log_sigma[0], table.log_sigma[1]
  i, ti = F._grid_cell(lat, -jnp.pi / 2, jnp.pi / n_b, n_b)
  j, tj = F._grid_cell(lon, -jnp.pi, 2 * jnp.pi / n_p, n_p)
  s, ws = F._grid_cell(jnp.clip(log_sigma, lo, hi), lo, (hi - lo) / n_s, n_s)
  cell = coefficients[i, j, s]
  c = cell[..., :48] + ws[..., None] * (cell[..., 48:] - cell[..., :48])
  c = c.reshape(c.shape[:-1] + (4, 4, 3))
  # c[..., a, b, :] multiplies ti^a tj^b: Horner in tj, then in ti.
  tj, ti = tj[..., None, None], ti[..., None]
  per_lat = c[..., :, 0, :] + tj * (c[..., :, 1, :] + tj * (c[..., :, 2, :] + tj * c[..., :, 3, :]))
  g = per_lat[..., 0, :] + ti * (per_lat[..., 1, :] + ti * (per_lat[..., 2, :] +
                                                            ti * per_lat[..., 3, :]))
  scale = rho2 / (obj.mu_d * jp.GRAVITY)
  rest = jnp.stack([scale * g[..., 0], scale * g[..., 1], scale * g[..., 2] / k], -1)
  return jnp.where(moving[..., None], rest, 0.0)


def main():
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--out", default="experiments/results")
  parser.add_argument("--energy-batch", type=int, default=1_000_000)
  parser.add_argument("--fast-batch", type=int, default=1_000_000)
  parser.add_argument("--coupled-batch", type=int, default=100_000)
  parser.add_argument("--object", default="box1")
  parser.add_argument("--seed", type=int, default=0)
  args = parser.parse_args()

  obj = jp.TABLE_I[args.object]
  key = jax.random.PRNGKey(args.seed)
  scale = jnp.array([1.4, 1.4, 6.0])

  def twists(n):
    return jax.random.uniform(key, (n, 3), minval=-1, maxval=1) * scale

  start = time.perf_counter()
  table = jp.slide_table_for(obj)
  jax.block_until_ready(table.cells)
  table_s = time.perf_counter() - start
  # The fast model's lookups, all from the same integrated samples: the
  # library's (float16 trilinear cells), its cells in float32 and refined 3x
  # (16 MiB: does a bigger table cost the GPU?), and the bicubic cells before.
  refine = table.cells.shape[0] // (table.values.shape[0] - 1)
  makers = {"fast": lambda v: F._corner_cells(F._refine(v, refine)).astype(jnp.float16),
            "fast_float32_cells": lambda v: F._corner_cells(F._refine(v, refine)),
            "fast_refine3": lambda v: F._corner_cells(F._refine(v, 3)).astype(jnp.float16),
            "baseline_fast_bicubic": bicubic_cells}
  lookups, cells_s = {}, {}
  for name, make in makers.items():
    start = time.perf_counter()
    cells = jax.block_until_ready(make(table.values))
    cells_s[name] = time.perf_counter() - start  # what it adds to the integration
    if name == "baseline_fast_bicubic":
      lookups[name] = (lambda x, c: slide_fast_bicubic(obj, x, table, c), cells)
    else:
      lookups[name] = (lambda x, c: F.slide_fast(obj, x, c),
                       dataclasses.replace(table, cells=cells))

  rows = {}

  def record(name, fn, batch, *extra, **info):
    t = twists(batch)
    compile_s, run_s, memory = time_fn(fn, t, *extra)
    rows[name] = dict(batch=batch, compile_s=compile_s, run_s=run_s, per_s=batch / run_s,
                      memory_bytes=memory, **info)
    mem = f"{memory / 2**20:8.1f} MiB" if memory else "       n/a"
    print(f"{name:28s} batch {batch:>10,d}  compile {compile_s:6.2f} s  run {run_s * 1e3:9.2f} ms"
          f"  {batch / run_s:12.4g} /s  {mem}")

  torque = F.spin_torque(obj)
  record("energy", lambda t: F.slide_energy(obj, t), args.energy_batch)
  record("baseline_closed_form", lambda t: plain_closed_form(t, obj.mu_d, obj.inertia, torque),
         args.energy_batch)
  for name, (fn, cells) in lookups.items():
    cells_array = getattr(cells, "cells", cells)
    record(name, fn, args.fast_batch, cells,
           lookup_bytes=cells_array.shape[-1] * cells_array.dtype.itemsize,
           table_bytes=cells_array.size * cells_array.dtype.itemsize)
  record("coupled", lambda t: F.slide_coupled(obj, t), args.coupled_batch)
  record("baseline_euler_400", lambda t: yardstick_euler(obj, t), args.coupled_batch)

  ratios = dict(
      energy_over_baseline=rows["energy"]["per_s"] / rows["baseline_closed_form"]["per_s"],
      coupled_over_baseline=rows["coupled"]["per_s"] / rows["baseline_euler_400"]["per_s"],
      fast_over_coupled=rows["fast"]["per_s"] / rows["coupled"]["per_s"],
      fast_over_bicubic=rows["fast"]["per_s"] / rows["baseline_fast_bicubic"]["per_s"],
      fast_over_float32_cells=rows["fast"]["per_s"] / rows["fast_float32_cells"]["per_s"],
      fast_over_refine3=rows["fast"]["per_s"] / rows["fast_refine3"]["per_s"])
  # Accuracy of the baseline against the converged integrator, to show what
  # the speed buys.
  t = twists(2000)
  fine = np.asarray(F.slide_coupled(obj, t, step=0.05, span=16.0))
  acc = {}
  models = [("coupled", lambda x: F.slide_coupled(obj, x)),
            ("baseline_euler_400", lambda x: yardstick_euler(obj, x))]
  models += [(name, functools.partial(fn, c=cells)) for name, (fn, cells) in lookups.items()]
  for name, fn in models:
    err = np.abs(np.asarray(jax.jit(fn)(t)) - fine)
    acc[name] = dict(translation_p95_mm=float(np.percentile(np.hypot(err[:, 0], err[:, 1]), 95)
                                              * 1e3),
                     rotation_p95_rad=float(np.percentile(err[:, 2], 95)))
  print("ratios:", {k: round(v, 2) for k, v in ratios.items()})
  print("accuracy against a 4x finer integrator:", acc)
  result = dict(provenance=provenance(), machine=describe(), object=args.object, dtype="float32",
                slide_table_build_s=table_s, slide_table_cells_s=cells_s, models=rows,
                ratios=ratios, accuracy_vs_fine=acc)
  out = Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  tag = "" if jax.default_backend() == "cpu" else f"_{jax.default_backend()}"
  path = out / f"bench_model{tag}.json"
  path.write_text(json.dumps(result, indent=2))
  print(f"wrote {path}")


if __name__ == "__main__":
  main()
