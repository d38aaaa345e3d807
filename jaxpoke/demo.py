"""`run_demo`: one poking episode in MuJoCo with a Fig. 7-style footprint plot and a poke log.

Does not print: progress goes to the `progress` callback,
progress(stage: str, fraction: float, message: str), called with

- stage: "setup" (loading, compiling), "observe", "plan", "motion" (IK and
  Ruckig), "execute" (the 1 kHz loop), "render", "save", "done";
- fraction: [0, 1] of the whole demo, non-decreasing;
- message: one human-readable line.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import time
import warnings
from typing import Callable

import numpy as np

# A problem the Panda can poke: from y = -0.15 m it cannot push Box 1 towards
# +y at all (the impulse space), and the planner found no reachable plan.
DEFAULT_START = (0.45, -0.1, 0.0)  # [m, m, rad]
DEFAULT_GOAL = (0.6, 0.1, 0.8)  # [m, m, rad]
# The world the demo runs in, against the controller's belief: a table 20%
# rougher and an object 10% lighter than it believes, so that the demo shows
# the online identification of mu_d at work.
DEFAULT_WORLD_MU_SCALE = 1.2
DEFAULT_WORLD_MASS_SCALE = 0.9


@dataclasses.dataclass
class DemoResult:
  """rows: per-poke table rows (dicts, see `poke_row`), numbered from 1;
  final_error: (translation [m], rotation [rad]) of the true final pose from
  the goal; success: within the episode tolerance; wall_time [s]; sim_time
  [s]; plot_path, log_path: files written; video: path of the frames or None;
  violations: dict of limit-violation counts (jaxpoke.sim.episode_sim.Violations);
  notes: list[str] from the episode; perfect_knowledge: the controller knew
  the world's object; world: one line, the world against the belief ('' with
  perfect knowledge); mu_d_true, mu_d_prior, mu_d_final (and mass_*, [kg]):
  the world's, the belief's before the first poke and after the last;
  tool_time_constant_final [s]: the identified tool contact's (prior 0.02 s);
  support_spread_final: the identified support spread (1: the belief's own
  support); com_shift_final (2,) [m]: the identified CoM's shift from the
  camera's point, com_shift_true the world's; tolerance: ([m], [rad]) of success; episode: the EpisodeResult."""

  rows: list
  final_error: tuple
  success: bool
  wall_time: float
  sim_time: float
  plot_path: str
  log_path: str | None
  video: str | None
  violations: dict
  notes: list
  perfect_knowledge: bool = True
  world: str = ""
  mu_d_true: float = math.nan
  mu_d_prior: float = math.nan
  mu_d_final: float = math.nan
  mass_true: float = math.nan
  mass_prior: float = math.nan
  mass_final: float = math.nan
  tool_time_constant_final: float = math.nan
  support_spread_final: float = math.nan
  com_shift_final: tuple = (math.nan, math.nan)
  com_shift_true: tuple = (0.0, 0.0)
  tolerance: tuple = (0.005, 0.02)
  episode: object = dataclasses.field(repr=False, default=None)


def poke_row(record) -> dict:
  """One executed poke as a flat dict of JSON-ready values, `poke` counted from 1.

  to_goal_m, to_goal_rad: the true (MuJoCo) rest pose from the goal;
  miss_m, miss_rad: the true rest pose from the plan's predicted one;
  mu_d, mu_d_se, mass, mass_se: the belief's mu_d and mass [kg] after the
  poke and their standard errors (None without online identification)."""
  row = record.row()
  true, predicted = np.asarray(record.true_pose, float), np.asarray(record.predicted_pose, float)
  turn = float(np.mod(true[2] - predicted[2] + np.pi, 2 * np.pi) - np.pi)
  finite = lambda v: float(v) if math.isfinite(float(v)) else None
  row.update(
    poke=int(record.index) + 1,
    to_goal_m=row.pop("error_m"),
    to_goal_rad=row.pop("error_rad"),
    miss_m=float(np.hypot(*(true[:2] - predicted[:2]))),
    miss_rad=abs(turn),
    mu_d=finite(record.mu_d_estimate),
    mu_d_se=finite(record.mu_d_se),
    mass=finite(record.mass_estimate),
    mass_se=finite(record.mass_se),
  )
  return row


def video_backend_error() -> str | None:
  """Why frames cannot be rendered here (no OpenGL context), or None when they can."""
  try:
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
    # GLFW warns on stderr before it fails; the reason returned says it all.
    with warnings.catch_warnings():
      warnings.simplefilter("ignore")
      with mujoco.Renderer(model, 32, 32):
        pass
  except Exception as error:  # noqa: BLE001 - each GL backend fails in its own way
    return f"{type(error).__name__}: {error}"
  return None


def _footprint(obj, pose):
  from jaxpoke.rollout import body_points_to_world

  return np.asarray(body_points_to_world(np.asarray(pose, float), np.asarray(obj.contour)))


def plot_footprints(obj, result, path) -> str:
  """PNG like the paper's Fig. 7: planned poses, real rest poses, the goal, poke points."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  from matplotlib.patches import Polygon

  fig, ax = plt.subplots(figsize=(6, 6))

  def draw(pose, **kw):
    ax.add_patch(Polygon(_footprint(obj, pose), closed=True, **kw))

  draw(result.start, fill=False, ec="k", lw=1.5, label="start")
  draw(result.goal, fill=True, fc="tab:green", alpha=0.25, ec="tab:green", lw=2, label="goal")
  for i, rec in enumerate(result.pokes):
    draw(
      rec.predicted_pose,
      fill=False,
      ec="tab:blue",
      ls="--",
      lw=1,
      label="planned" if i == 0 else None,
    )
    draw(rec.true_pose, fill=False, ec="tab:red", lw=1.5, label="real" if i == 0 else None)
    c, s = np.cos(rec.pose_before[2]), np.sin(rec.pose_before[2])
    world = rec.pose_before[:2] + np.array([[c, -s], [s, c]]) @ rec.planned_point
    imp = np.array([[c, -s], [s, c]]) @ rec.planned_impulse
    # The impulse [N s] drawn at 0.3 m per N s, ending at the poke point.
    tail = world - 0.3 * imp
    ax.annotate("", world, tail, arrowprops=dict(arrowstyle="->", color="tab:purple"))
    ax.text(*(tail - 0.02 * imp / max(np.linalg.norm(imp), 1e-9)), str(i + 1), color="tab:purple")
  if result.pokes:
    ax.plot([], [], color="tab:purple", lw=1, label="impulse, numbered by poke")
  ax.set_aspect("equal")
  ax.autoscale_view()
  ax.set_xlabel("x [m]")
  ax.set_ylabel("y [m]")
  e = result.final_error
  ax.set_title(f"{len(result.pokes)} poke(s): {e[0] * 1e3:.1f} mm, {e[1]:.3f} rad from the goal")
  ax.legend(loc="best", fontsize=8)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)
  return str(path)


class _Recorder:
  """Renders a frame at every camera frame (30 Hz) through mujoco.Renderer."""

  def __init__(self, model, width=480, height=360):
    import mujoco

    self.renderer = mujoco.Renderer(model, height, width)
    self.frames = []
    self.camera = mujoco.MjvCamera()
    self.camera.lookat[:] = (0.5, 0.0, 0.1)
    self.camera.distance, self.camera.azimuth, self.camera.elevation = 1.6, 200.0, -35.0

  def __call__(self, sim):
    self.renderer.update_scene(sim.data, self.camera)
    self.frames.append(self.renderer.render().copy())


def run_demo(
  object: str = "box1",
  start=DEFAULT_START,
  goal=DEFAULT_GOAL,
  seed: int = 0,
  closed_loop: bool = True,
  out_dir: str = "out/demo",
  progress: Callable[[str, float, str], None] | None = None,
  *,
  video: bool = False,
  poke_budget: int = 4,
  tolerance=(0.005, 0.02),
  perfect_knowledge: bool = False,
  world_mu_scale: float = DEFAULT_WORLD_MU_SCALE,
  world_mass_scale: float = DEFAULT_WORLD_MASS_SCALE,
) -> DemoResult:
  """Runs one episode (jaxpoke.sim.episode.run_episode) and writes a PNG and a poke log.

  object: a TABLE_I name or a JSON spec path (jaxpoke.objects.load_object),
  the controller's belief; start, goal: (3,) [m, m, rad]; seed: sensor
  noise; out_dir: where footprints.png, poke_log.csv (+ sidecars) and
  optionally frames.npz go (created; those files are replaced).
  perfect_knowledge: the world is the belief's own object; else MuJoCo
  simulates the belief with mu_d scaled by world_mu_scale and mass (and
  inertia) by world_mass_scale, and the controller identifies both online and
  plans, aims and rehearses with what it identified from the next poke on.
  video: render 30 Hz frames with mujoco.Renderer.
  Raises ValueError for bad input, a video without an OpenGL backend included.
  """
  t0 = time.perf_counter()
  report = progress if progress is not None else (lambda *a: None)
  report("setup", 0.0, f"loading {object}")
  if video:
    why = video_backend_error()
    if why:
      raise ValueError(f"video needs an OpenGL backend (MUJOCO_GL=egl or osmesa): {why}")
  from jaxpoke.logs import save_log
  from jaxpoke.objects import load_object
  from jaxpoke.sim.config import EpisodeConfig, EstimateConfig
  from jaxpoke.sim.episode import run_episode
  from jaxpoke.sim.world import World, describe, scaled_object

  belief = load_object(object)
  if perfect_knowledge:
    world, world_line = World(belief), ""
    estimates = EstimateConfig()
  else:
    world = World(scaled_object(belief, mu_d=world_mu_scale, mass=world_mass_scale))
    world_line = describe(world, belief)
    estimates = EstimateConfig(identify=True, update_belief=True)
  out = pathlib.Path(out_dir)
  out.mkdir(parents=True, exist_ok=True)
  config = EpisodeConfig(
    closed_loop=closed_loop, poke_budget=poke_budget, tolerance=tuple(tolerance),
    estimates=estimates,
  )

  def episode_progress(stage, fraction, message):
    report(stage, 0.05 + 0.85 * fraction, message)

  recorder = None
  if video:
    from jaxpoke.sim.episode_sim import EpisodeSim

    probe = EpisodeSim(world, np.asarray(start, float), config, np.random.default_rng(0))
    recorder = _Recorder(probe.model)
  result = run_episode(
    world,
    start,
    goal,
    config,
    belief=None if perfect_knowledge else belief,
    seed=seed,
    object_id=object,
    progress=episode_progress,
    frame_hook=recorder,
  )
  report("save", 0.92, "writing the footprint plot and the poke log")
  # Again: a folder removed during the minutes of the episode would make
  # save_log fail on its hidden temporary file.
  out.mkdir(parents=True, exist_ok=True)
  plot_path = plot_footprints(belief, result, out / "footprints.png")
  log_path = None
  if result.log is not None:
    log_path = str(save_log(result.log, out / "poke_log.csv", overwrite=True))
  video_path = None
  if recorder is not None and recorder.frames:
    report("render", 0.95, f"saving {len(recorder.frames)} frames")
    video_path = str(out / "frames.npz")
    np.savez_compressed(video_path, frames=np.array(recorder.frames), fps=30)
  report(
    "done",
    1.0,
    f"final error {result.final_error[0] * 1e3:.1f} mm, {result.final_error[1]:.3f} rad",
  )
  final_belief = result.belief if result.belief is not None else belief
  identified = [r for r in result.pokes if math.isfinite(r.mu_d_estimate)]
  return DemoResult(
    rows=[poke_row(r) for r in result.pokes],
    final_error=tuple(float(x) for x in result.final_error),
    success=result.success,
    wall_time=time.perf_counter() - t0,
    sim_time=result.sim_time,
    plot_path=plot_path,
    log_path=log_path,
    video=video_path,
    violations=dataclasses.asdict(result.violations),
    notes=list(result.notes),
    perfect_knowledge=bool(result.perfect_knowledge),
    world=world_line,
    mu_d_true=float(world.obj.mu_d),
    mu_d_prior=float(belief.mu_d),
    mu_d_final=identified[-1].mu_d_estimate if identified else float(final_belief.mu_d),
    mass_true=float(world.obj.mass),
    mass_prior=float(belief.mass),
    mass_final=identified[-1].mass_estimate if identified else float(final_belief.mass),
    tool_time_constant_final=(identified[-1].tool_time_constant_estimate if identified
                              else math.nan),
    support_spread_final=(identified[-1].support_spread_estimate if identified else math.nan),
    com_shift_final=(tuple(identified[-1].com_shift_estimate) if identified
                     else (math.nan, math.nan)),
    com_shift_true=tuple(float(v) for v in np.asarray(world.obj.com_offset)
                         - np.asarray(belief.com_offset)),
    tolerance=tuple(float(v) for v in tolerance),
    episode=result,
  )
