"""MJX poke scene: compile time, physics steps/s, agreement with C MuJoCo, uses.

Sections (each can be skipped):

- throughput: the batched strike rollout (models/scene_mjx.xml, Panda under
  computed torque striking Box 1) at each --batch size: compile time and run
  time separately, physics steps/s = batch * steps / run time.
- agreement: free slides of Table I boxes from random twists, MJX against C
  MuJoCo on the same XML and timestep, and the coupled JAX model against
  MJX; the timestep study (MJX and C MuJoCo at each --timesteps against C
  MuJoCo at 1e-4 s).
- uses: (a) MJX strikes from a straight strike at several speeds against
  the analytic predictions, slide(post-impact twist measured in MJX) and
  slide(impulse_to_twist(delivered impulse)); (b) the same as a PokeLog
  (written to <out>/bench_mjx_log.npz); (d) d rest pose / d speed scale
  through the scan (jax.jacfwd) against finite differences on MJX and the
  analytic model's gradient.

Device-agnostic: writes <out>/bench_mjx.json on CPU, bench_mjx_gpu.json on a GPU.

  python experiments/bench_mjx.py --batch 8 32 --steps 200
  python experiments/bench_mjx.py --batch 1024 8192 --skip-agreement   # on a GPU
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxpoke import TABLE_I, impulse_to_twist, slide
from jaxpoke.sim import free_object, mjx_rollout, mjx_scene
from provenance import describe, provenance

SEED = 0
POKE_POINT = np.array([0.55 - 0.1185 - 0.015, 0.0])  # tip centre on Box 1's -x face
BOX_POSE = np.array([0.55, 0.0, 0.0])


def _timed(fn, *args):
  start = time.perf_counter()
  out = jax.block_until_ready(fn(*args))
  return out, time.perf_counter() - start


# --------------------------------------------------------------------------
# A straight strike of Box 1 (pure JAX reference, so gradients reach the speed).


class _Solution(NamedTuple):
  q: np.ndarray
  joint_velocity: np.ndarray
  speed: float
  directional_mass: float


# poking_ik's answer for POKE_POINT at 0.082 m along +x, 0.12 N s on 0.21 kg, e_r 0.11
# (for machines without pinocchio, e.g. the GPU image).
_STORED_SOLUTION = _Solution(
    np.array([-0.8401162, -1.58827218, 2.51874067, -2.84760148, -1.9401195, 2.44538456,
              -2.73319883]),
    np.array([-1.19981677, -1.70493747, -0.798010596, 1.43774017, -0.309763012,
              -0.0709464196, 0.0]), 0.5234589355907515, 12.485892142134384)


def poke_solution(height=0.082):
  try:
    from jaxpoke.robot import poking_ik
  except ImportError:
    return _STORED_SOLUTION
  s = poking_ik(np.array([*POKE_POINT, height]), np.array([1.0, 0.0]), impulse=0.12,
                object_mass=0.21, restitution=0.11)[0]
  return _Solution(s.q, s.joint_velocity, s.speed, s.directional_mass)


def strike_setup(scene, objects, poses, speed_scales, before=0.06, after=0.9):
  sol = poke_solution()
  params = mjx_scene.box_params(objects)
  model, in_axes = mjx_scene.batch_model(scene, params)
  dt = float(scene.mj_model.opt.timestep)
  n = len(objects)

  def inputs(scales):
    ref = jax.vmap(lambda s: mjx_rollout.strike_reference(
        sol.q, sol.joint_velocity, s, jnp.zeros(7), dt, before, after))(scales)
    qpos = jnp.concatenate([ref.q[:, 0], mjx_scene.box_qpos(
        jnp.asarray(poses), jnp.asarray(params.size)[:, 2])], -1)
    qvel = jnp.zeros((n, 13)).at[:, :7].set(ref.dq[:, 0])
    return qpos, qvel, ref

  steps = int(round((before + after) / dt))
  return sol, params, model, in_axes, inputs, steps


def bench_throughput(scene, batches, after):
  rows = []
  for batch in batches:
    objects = [TABLE_I["box1"]] * batch
    poses = np.tile(BOX_POSE, (batch, 1))
    scales = jnp.linspace(0.6, 1.2, batch)
    _, _, model, in_axes, inputs, steps = strike_setup(scene, objects, poses, scales,
                                                       after=after)
    qpos, qvel, ref = inputs(scales)
    strike = mjx_rollout.make_strike(scene, steps)
    _, compile_and_run = _timed(strike, model, in_axes, qpos, qvel, ref)
    runs = [_timed(strike, model, in_axes, qpos, qvel, ref)[1] for _ in range(3)]
    run = float(np.median(runs))
    row = dict(batch=batch, steps=steps, compile_s=compile_and_run - run, run_s=run,
               physics_steps_per_s=batch * steps / run)
    print(f"strike batch {batch:6d}: compile {row['compile_s']:.1f} s, run {run:.3f} s "
          f"({steps} steps), {row['physics_steps_per_s']:.3g} physics steps/s", flush=True)
    rows.append(row)
  return rows


# --------------------------------------------------------------------------
# Free slides: MJX against C MuJoCo, the coupled model against MJX, timesteps.


def _stats(a, b):
  diff = np.asarray(a) - np.asarray(b)
  trans, rot = np.hypot(diff[:, 0], diff[:, 1]), np.abs(diff[:, 2])
  return dict(translation_median_mm=1e3 * float(np.median(trans)),
              translation_p95_mm=1e3 * float(np.percentile(trans, 95)),
              translation_max_mm=1e3 * float(trans.max()),
              rotation_median_rad=float(np.median(rot)),
              rotation_p95_rad=float(np.percentile(rot, 95)), rotation_max_rad=float(rot.max()))


def bench_agreement(n_twists, timesteps, boxes):
  rng = np.random.default_rng(SEED)
  out = dict(n_twists_per_box=n_twists, boxes=list(boxes), by_timestep={})
  twists = {name: free_object.random_twists(rng, n_twists) for name in boxes}
  truth = {name: free_object.simulate_twists(TABLE_I[name], twists[name], timestep=1e-4,
                                             processes=2) for name in boxes}
  coupled = {name: np.asarray(slide(TABLE_I[name], twists[name])) for name in boxes}
  cat = lambda d: np.concatenate([d[name] for name in boxes])
  out["coupled_vs_c_1em4"] = _stats(cat(coupled), cat(truth))
  for dt in timesteps:
    got, same = {}, {}
    compile_s = 0.0
    for name in boxes:
      xml = mjx_scene.free_object_mjcf(TABLE_I[name], dt)
      model = mujoco.MjModel.from_xml_string(xml)
      fn = mjx_rollout.make_free_slide(model, slide_time=1.6)
      start = time.perf_counter()
      got[name] = np.asarray(fn(mjx.put_model(model), jnp.asarray(twists[name])))
      compile_s += time.perf_counter() - start
      same[name] = np.array([free_object.twist_in_sim(free_object.FreeObjectSim(xml), t, 4.0)
                             for t in twists[name]])
    row = dict(mjx_vs_c_same_xml=_stats(cat(got), cat(same)),
               mjx_vs_c_1em4=_stats(cat(got), cat(truth)),
               c_vs_c_1em4=_stats(cat(same), cat(truth)),
               coupled_vs_mjx=_stats(cat(coupled), cat(got)), compile_and_run_s=compile_s)
    out["by_timestep"][f"{dt:g}"] = row
    print(f"dt {dt:g}: MJX-C same xml {row['mjx_vs_c_same_xml']}\n"
          f"  MJX-C(1e-4) {row['mjx_vs_c_1em4']}\n  C(dt)-C(1e-4) {row['c_vs_c_1em4']}\n"
          f"  coupled-MJX {row['coupled_vs_mjx']}", flush=True)
  return out


# --------------------------------------------------------------------------
# Uses: (a) analytic predictions, (b) logs, (d) gradients.


def bench_uses(scene, out_dir, n_speeds, masses):
  from jaxpoke.logs import PokeLog, save_log
  scales = np.linspace(0.5, 1.2, n_speeds)
  scales = np.tile(scales, len(masses))
  mass = np.repeat(masses, n_speeds)
  objects = [TABLE_I["box1"].replace(mass=jnp.asarray(m), inertia=TABLE_I["box1"].inertia
                                     * m / 0.21) for m in mass]
  n = len(objects)
  poses = np.tile(BOX_POSE, (n, 1))
  sol, params, model, in_axes, inputs, steps = strike_setup(scene, objects, poses, scales)
  strike = mjx_rollout.make_strike(scene, steps)
  qpos, qvel, ref = inputs(jnp.asarray(scales))
  result, seconds = _timed(strike, model, in_axes, qpos, qvel, ref)
  rest = np.asarray(result.rest_pose)
  # (a) rest pose predictions from MJX's own post-impact twist and impulse.
  pred_twist, pred_impulse = [], []
  for i, obj in enumerate(objects):
    post_pose = np.asarray(result.post_pose[i])
    twist_w = np.asarray(result.post_twist[i])
    c, s = np.cos(post_pose[2]), np.sin(post_pose[2])
    body = np.array([c * twist_w[0] + s * twist_w[1], -s * twist_w[0] + c * twist_w[1],
                     twist_w[2]])
    pred_twist.append(_compose(post_pose, np.asarray(slide(obj, body))))
    c0, s0 = np.cos(poses[i, 2]), np.sin(poses[i, 2])
    imp = np.asarray(result.impulse[i])
    imp_body = np.array([c0 * imp[0] + s0 * imp[1], -s0 * imp[0] + c0 * imp[1]])
    point = np.array([-0.1185, 0.0])
    pred_impulse.append(_compose(poses[i], np.asarray(
        slide(obj, impulse_to_twist(obj, point, imp_body)))))
  uses = dict(n=n, masses=list(map(float, masses)), compile_and_run_s=seconds,
              slide_of_post_twist_vs_mjx=_stats(pred_twist, rest),
              slide_of_impulse_vs_mjx=_stats(pred_impulse, rest))
  print("(a) slide(post twist) vs MJX", uses["slide_of_post_twist_vs_mjx"])
  print("(a) slide(impulse_to_twist(impulse)) vs MJX", uses["slide_of_impulse_vs_mjx"])
  # (b) the strikes as a poke log.
  log = PokeLog.from_arrays(
      object_id=[f"box1_m{m:.2f}" for m in mass], pose_before=poses,
      contact_point=np.tile([-0.1185, 0.0], (n, 1)), pose_after=rest,
      impulse=np.asarray(result.impulse), tool_velocity=np.stack(
          [np.asarray(result.tool_speed), np.zeros(n)], -1),
      directional_mass=np.full(n, sol.directional_mass),
      meta=dict(source="jaxpoke.sim.mjx_rollout strike", timestep=float(
          scene.mj_model.opt.timestep)))
  save_log(log, out_dir / "bench_mjx_log.npz")
  uses["log_rows"] = len(log.object_id)
  # (d) d rest / d speed scale through the scan, FD on MJX, analytic.
  uses["gradient"] = bench_gradient(scene, sol)
  return uses


def _compose(pose, rel):
  c, s = np.cos(pose[2]), np.sin(pose[2])
  return np.array([pose[0] + c * rel[0] - s * rel[1], pose[1] + s * rel[0] + c * rel[1],
                   pose[2] + rel[2]])


def bench_gradient(scene, sol, scale=0.9, eps=0.02):
  obj = TABLE_I["box1"]
  _, params, model, in_axes, inputs, steps = strike_setup(scene, [obj], BOX_POSE[None],
                                                          np.array([scale]))
  strike = mjx_rollout.make_strike(scene, steps)

  def rest_x(s):
    qpos, qvel, ref = inputs(jnp.reshape(s, (1,)))
    return strike(model, in_axes, qpos, qvel, ref).rest_pose[0]

  start = time.perf_counter()
  grad = np.asarray(jax.block_until_ready(jax.jacfwd(rest_x)(jnp.asarray(scale))))
  grad_s = time.perf_counter() - start
  plus, minus = np.asarray(rest_x(scale + eps)), np.asarray(rest_x(scale - eps))
  fd = (plus - minus) / (2 * eps)
  # Analytic: impulse = e-dependent multiple of the tool speed (eq. 15), slide distance ~ speed^2.
  v0 = sol.speed * scale
  lam = sol.directional_mass

  def analytic(s):
    from jaxpoke import delivered_impulse
    impulse = delivered_impulse(sol.speed * s, obj.mass, lam, 0.11)
    return slide(obj, impulse_to_twist(obj, jnp.array([-0.1185, 0.0]),
                                       jnp.stack([impulse, 0.0 * impulse])))

  ana = np.asarray(jax.jacfwd(analytic)(jnp.asarray(scale)))
  row = dict(speed_scale=scale, tool_speed=v0, jacfwd_through_scan=grad.tolist(),
             finite_difference=fd.tolist(), analytic=ana.tolist(), jacfwd_s=grad_s)
  print("(d) d rest / d scale: scan", grad, "FD", fd, "analytic", ana, flush=True)
  return row


def main():
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("experiments/results"))
  parser.add_argument("--batch", type=int, nargs="+", default=[8])
  parser.add_argument("--after", type=float, default=0.3,
                      help="[s] simulated after the nominal impact in the throughput runs")
  parser.add_argument("--timesteps", type=float, nargs="+", default=[1e-3, 2e-3, 5e-3])
  parser.add_argument("--twists", type=int, default=8, help="free-slide twists per box")
  parser.add_argument("--boxes", nargs="+", default=["box1", "box3"])
  parser.add_argument("--skip-throughput", action="store_true")
  parser.add_argument("--skip-agreement", action="store_true")
  parser.add_argument("--skip-uses", action="store_true")
  args = parser.parse_args()
  args.out.mkdir(parents=True, exist_ok=True)
  info = describe(mujoco=mujoco.__version__)
  print(info, flush=True)
  scene = mjx_scene.load_scene()
  report = dict(provenance=provenance(), machine=info, timestep=mjx_scene.TIMESTEP,
                iterations=mjx_scene.ITERATIONS, ls_iterations=mjx_scene.LS_ITERATIONS)
  name = "bench_mjx.json" if info["backend"] == "cpu" else "bench_mjx_gpu.json"
  path = args.out / name

  def save():
    path.write_text(json.dumps(report, indent=1))

  if not args.skip_throughput:
    report["throughput"] = bench_throughput(scene, args.batch, args.after)
    save()
  if not args.skip_agreement:
    report["agreement"] = bench_agreement(args.twists, args.timesteps, args.boxes)
    save()
  if not args.skip_uses:
    report["uses"] = bench_uses(scene, args.out, n_speeds=3, masses=np.array([0.21, 0.6]))
    save()
  print("wrote", path)


if __name__ == "__main__":
  main()
