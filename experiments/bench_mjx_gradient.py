"""d rest pose / d poke through MJX (issue 7, use (d)) against finite differences and the model.

For --pokes random single pokes of a TABLE_I box at rest at (0.5, 0, 0),
poke variables v = (u, magnitude [N s], alpha [rad]) as the planner's
(contour parameter, impulse magnitude, angle from the inward normal), the
Jacobian (3 x 3) of the world rest pose (x, y, theta) after the poke:

- mjx_ad: jax.jacfwd through jaxpoke.sim.mjx_refine.make_poke_rollout (the
  poke as a 2 ms force, the slide to rest), traced under
  mjx_gradient.safe_solver_sqrt (without it: NaN);
- c_secant: the reference, least-squares slopes of C MuJoCo's rest pose
  (same timestep, converged solver: free_object.object_mjcf(obj, dt)) over
  +-SECANT_HALF_WIDTH per variable; mjx_secant: the same on MJX;
- mjx_fd: tight central differences of MJX at each --fd-steps (relative to
  FD_SCALE), to show why they are no reference (the rest pose jumps);
- coupled: jax.jacfwd of jaxpoke.poke(model="coupled") (force duration 0).

Reports relative errors ||W (J - J_ref)|| / ||W J_ref|| (W: rows weighted
as the planner's cost, 1 m ~ 10 rad, columns by FD_SCALE), column cosines,
and the MJX rest pose's jitter under 1e-5 relative input noise. --x64 runs MJX in float64. Writes <out>/bench_mjx_gradient.json
(CPU) or bench_mjx_gradient_gpu.json.

  .venv/bin/python experiments/bench_mjx_gradient.py --pokes 3      # CPU, a few minutes
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import mujoco
import numpy as np

SEED = 0
POSE0 = np.array([0.5, 0.0, 0.0])
FD_SCALE = np.array([1.0, 0.297, 0.36])  # u, max impulse of Box 1 [N s], cone [rad]
# The rest pose is a smooth trend plus jumps of ~0.1-0.3 mm and ~1-4 mrad
# every ~1e-3 rad of angle or ~0.3% of magnitude (the box's 4 corner
# contacts hop after the poke; measured on C MuJoCo, converged solver, at
# 2 ms and at 0.1 ms): the reference slope is a least-squares line over
# this half-width per variable (u: ~4 mm along the contour), not a tight
# central difference.
SECANT_HALF_WIDTH = np.array([0.005, 0.005, 0.015])  # u, magnitude [N s], alpha [rad]


def _rel(a, b):
  return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12))


def _cosines(a, b):
  num = np.sum(a * b, 0)
  den = np.linalg.norm(a, axis=0) * np.linalg.norm(b, axis=0) + 1e-30
  return (num / den).tolist()


def run(args):
  import jax.numpy as jnp
  from mujoco import mjx

  from jaxpoke import TABLE_I, contour_point, impulse_from_angle, poke
  from jaxpoke.planning.problem import DEFAULT_CORNER_MARGIN
  from jaxpoke.sim import free_object, mjx_gradient, mjx_refine, mjx_scene

  obj = TABLE_I[args.object]
  margin = DEFAULT_CORNER_MARGIN
  rng = np.random.default_rng(SEED)
  pokes = np.stack(
    [
      rng.uniform(0, 1, args.pokes),
      rng.uniform(0.3, 0.9, args.pokes) * 0.297,
      rng.uniform(-0.25, 0.25, args.pokes),
    ],
    -1,
  )
  dtype = jnp.float64 if args.x64 else jnp.float32
  mj_model = mujoco.MjModel.from_xml_string(mjx_scene.free_object_mjcf(obj, args.timestep))
  model = mjx.put_model(mj_model)
  rollout = mjx_refine.make_poke_rollout(mj_model)
  c_scene = free_object.object_mjcf(obj, args.timestep)

  def point_impulse(v):
    point, normal = contour_point(obj, v[..., 0], margin)
    return point, impulse_from_angle(normal, v[..., 1], v[..., 2])

  def rest(v):  # (N, 3) -> (N, 3) world rest poses
    point, impulse = point_impulse(v)
    return rollout(model, POSE0, point[:, None], impulse[:, None], 1).poses[:, -1]

  rest_jit = jax.jit(mjx_gradient.traced_safely(rest))
  jac = jax.jit(mjx_gradient.traced_safely(jax.vmap(jax.jacfwd(lambda v: rest(v[None])[0]))))
  plain_jac = jax.jit(jax.vmap(jax.jacfwd(lambda v: rest(v[None])[0])))

  def coupled(v):
    point, impulse = point_impulse(v)
    return poke(obj, jnp.asarray(POSE0, jnp.float32), point, impulse, "coupled")

  coupled_jac = jax.jit(jax.jacfwd(coupled))

  def c_rest(v):
    point, impulse = (np.asarray(a, float) for a in point_impulse(jnp.asarray(v, jnp.float32)))
    return mjx_refine.simulate_pokes_c(c_scene, POSE0, point[None], impulse[None])[-1]

  v_all = jnp.asarray(pokes, dtype)
  t0 = time.perf_counter()
  j_ad = np.asarray(jax.block_until_ready(jac(v_all)))
  ad_s = time.perf_counter() - t0
  unpatched_finite = None
  if args.unpatched:
    unpatched_finite = bool(np.all(np.isfinite(np.asarray(plain_jac(v_all[:1])))))
  rows = []
  offsets = np.linspace(-1, 1, args.secant_points)[:, None] * SECANT_HALF_WIDTH  # (P, 3)
  weight = np.array([1.0, 1.0, 0.1])[:, None] * FD_SCALE[None]  # rows: the planner's w1, w2

  def secant(values):
    # (3 variables, P, 3) rest poses -> (3, 3) least-squares slopes.
    x = offsets.T - offsets.mean(0)[:, None]  # (3, P)
    y = values - values.mean(1, keepdims=True)
    return (np.sum(x[:, :, None] * y, 1) / np.sum(x * x, 1)[:, None]).T

  for i, v in enumerate(pokes):
    # Every MJX evaluation of this poke in one batched rollout: tight central
    # differences, the secant points, jitter.
    steps = np.asarray(args.fd_steps)[:, None, None] * np.diag(FD_SCALE)[None]  # (S, 3, 3)
    tight = np.concatenate([v + steps, v - steps]).reshape(-1, 3)
    line = (v + offsets[None] * np.eye(3)[:, None]).reshape(-1, 3)  # (3 * P, 3)
    jitter = v * (1 + 1e-5 * rng.normal(size=(4, 3)))
    out = np.asarray(rest_jit(jnp.asarray(np.concatenate([v[None], tight, line, jitter]), dtype)))
    n = len(tight) // 2
    plus, minus = out[1 : 1 + n].reshape(-1, 3, 3), out[1 + n : 1 + 2 * n].reshape(-1, 3, 3)
    fd = {
      f"{h:g}": ((plus[s] - minus[s]) / (2 * np.diag(steps[s]))[:, None]).T
      for s, h in enumerate(args.fd_steps)
    }
    mjx_secant = secant(out[1 + 2 * n : 1 + 2 * n + len(line)].reshape(3, -1, 3))
    c_values = np.array([c_rest(x) for x in line]).reshape(3, -1, 3)
    c_secant = secant(c_values)
    c0 = c_rest(v)
    j_coupled = np.asarray(coupled_jac(jnp.asarray(v, jnp.float32)))
    ad = j_ad[i]
    rel = lambda a, b: _rel(a * weight, b * weight)
    row = dict(
      poke=v.tolist(),
      rest_mjx=out[0].tolist(),
      rest_c=c0.tolist(),
      rest_jitter_mm=float(1e3 * np.max(np.hypot(*(out[-4:, :2] - out[0, :2]).T))),
      rest_jitter_rad=float(np.max(np.abs(out[-4:, 2] - out[0, 2]))),
      mjx_ad=ad.tolist(),
      c_secant=c_secant.tolist(),
      mjx_secant=mjx_secant.tolist(),
      coupled=j_coupled.tolist(),
      mjx_fd={k: f.tolist() for k, f in fd.items()},
      ad_vs_c_secant=rel(ad, c_secant),
      coupled_vs_c_secant=rel(j_coupled, c_secant),
      mjx_secant_vs_c_secant=rel(mjx_secant, c_secant),
      ad_vs_coupled=rel(ad, j_coupled),
      mjx_fd_vs_c_secant={k: rel(f, c_secant) for k, f in fd.items()},
      cos_ad_c_secant=_cosines(ad * weight, c_secant * weight),
      cos_coupled_c_secant=_cosines(j_coupled * weight, c_secant * weight),
    )
    rows.append(row)
    print(
      f"poke {i} v={np.round(v, 3)}: relative to the C secant: AD {row['ad_vs_c_secant']:.3f}, "
      f"coupled {row['coupled_vs_c_secant']:.3f}, MJX secant "
      f"{row['mjx_secant_vs_c_secant']:.3f}, MJX tight FD {row['mjx_fd_vs_c_secant']}; "
      f"AD vs coupled {row['ad_vs_coupled']:.3f}; jitter {row['rest_jitter_mm']:.3f} mm "
      f"{row['rest_jitter_rad']:.4f} rad",
      flush=True,
    )
    print(
      "  AD\n",
      np.round(ad, 4),
      "\n  C secant\n",
      np.round(c_secant, 4),
      "\n  coupled\n",
      np.round(j_coupled, 4),
      flush=True,
    )
  med = lambda key: float(np.median([r[key] for r in rows]))
  summary = dict(
    ad_vs_c_secant_median=med("ad_vs_c_secant"),
    coupled_vs_c_secant_median=med("coupled_vs_c_secant"),
    mjx_secant_vs_c_secant_median=med("mjx_secant_vs_c_secant"),
    ad_vs_coupled_median=med("ad_vs_coupled"),
    mjx_fd_vs_c_secant_median={
      k: float(np.median([r["mjx_fd_vs_c_secant"][k] for r in rows]))
      for k in rows[0]["mjx_fd_vs_c_secant"]
    },
    jitter_mm_median=med("rest_jitter_mm"),
    jitter_rad_median=med("rest_jitter_rad"),
  )
  print("summary", summary, flush=True)
  return dict(
    object=args.object,
    timestep=args.timestep,
    x64=args.x64,
    pokes=args.pokes,
    fd_steps=list(args.fd_steps),
    fd_scale=FD_SCALE.tolist(),
    secant_half_width=SECANT_HALF_WIDTH.tolist(),
    secant_points=args.secant_points,
    jacfwd_compile_and_run_s=ad_s,
    unpatched_jacobian_finite=unpatched_finite,
    summary=summary,
    rows=rows,
  )


def main():
  parser = argparse.ArgumentParser(
    description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
  )
  parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("experiments/results"))
  parser.add_argument("--object", default="box1")
  parser.add_argument("--pokes", type=int, default=3)
  parser.add_argument("--timestep", type=float, default=2e-3)
  parser.add_argument(
    "--fd-steps",
    type=float,
    nargs="+",
    default=[1e-3, 1e-2],
    help="central-difference steps, relative to FD_SCALE (first: C FD's)",
  )
  parser.add_argument(
    "--secant-points", type=int, default=9, help="points of each least-squares secant"
  )
  parser.add_argument("--x64", action="store_true", help="MJX in float64")
  parser.add_argument(
    "--unpatched",
    action="store_true",
    help="also compile the Jacobian without the safe sqrt (expect NaN)",
  )
  args = parser.parse_args()
  if args.x64:
    jax.config.update("jax_enable_x64", True)
  from provenance import describe, provenance

  args.out.mkdir(parents=True, exist_ok=True)
  info = describe(mujoco=mujoco.__version__)
  print(info, flush=True)
  report = dict(provenance=provenance(), machine=info, **run(args))
  suffix = "_x64" if args.x64 else ""
  name = (
    f"bench_mjx_gradient{suffix}.json"
    if info["backend"] == "cpu"
    else f"bench_mjx_gradient{suffix}_gpu.json"
  )
  (args.out / name).write_text(json.dumps(report, indent=1))
  print("wrote", args.out / name)


if __name__ == "__main__":
  main()
