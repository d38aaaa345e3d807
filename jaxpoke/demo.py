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
import os
import pathlib
import time
from typing import Callable

import numpy as np

# A problem the Panda can poke: from y = -0.15 m it cannot push Box 1 towards
# +y at all (the impulse space), and the planner found no reachable plan.
DEFAULT_START = (0.45, -0.1, 0.0)  # [m, m, rad]
DEFAULT_GOAL = (0.6, 0.1, 0.8)  # [m, m, rad]
DEFAULT_COMPILATION_CACHE = "~/.cache/jaxpoke/jax"


@dataclasses.dataclass
class DemoResult:
  """rows: per-poke table rows (dicts, see PokeRecord.row); final_error: (translation [m],
  rotation [rad]); success: within the episode tolerance; wall_time [s];
  sim_time [s]; plot_path, log_path: files written; video: path, or None
  with the reason in `video_note`; violations: dict of limit-violation counts;
  notes: list[str] from the episode; episode: the EpisodeResult."""

  rows: list
  final_error: tuple
  success: bool
  wall_time: float
  sim_time: float
  plot_path: str
  log_path: str | None
  video: str | None
  video_note: str
  violations: dict
  notes: list
  episode: object = dataclasses.field(repr=False, default=None)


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
  ax.plot([0], [0], "ks")
  ax.set_aspect("equal")
  ax.autoscale_view()
  ax.set_xlabel("x [m]")
  ax.set_ylabel("y [m]")
  e = result.final_error
  ax.set_title(f"{len(result.pokes)} poke(s): final error {e[0] * 1e3:.1f} mm, {e[1]:.3f} rad")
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
  compilation_cache: str | None = DEFAULT_COMPILATION_CACHE,
) -> DemoResult:
  """Runs one episode (jaxpoke.sim.episode.run_episode) and writes a PNG and a poke log.

  object: a TABLE_I name or a JSON spec path (jaxpoke.objects.load_object);
  start, goal: (3,) [m, m, rad]; seed: sensor noise; out_dir: where
  footprints.png, poke_log.csv (+ sidecars) and optionally frames go;
  video: render 30 Hz frames with mujoco.Renderer (skipped, with the reason
  in `video_note`, when no GL backend exists); compilation_cache: JAX's
  persistent compilation cache folder (None: off) so that a second demo
  does not compile the planner again.
  """
  t0 = time.perf_counter()
  report = progress if progress is not None else (lambda *a: None)
  report("setup", 0.0, f"loading {object}")
  if compilation_cache:
    import jax

    jax.config.update("jax_compilation_cache_dir", os.path.expanduser(compilation_cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
  from jaxpoke.logs import save_log
  from jaxpoke.objects import load_object
  from jaxpoke.sim.config import EpisodeConfig
  from jaxpoke.sim.episode import run_episode
  from jaxpoke.sim.episode_sim import EpisodeSim

  obj = load_object(object)
  out = pathlib.Path(out_dir)
  out.mkdir(parents=True, exist_ok=True)
  config = EpisodeConfig(
    closed_loop=closed_loop, poke_budget=poke_budget, tolerance=tuple(tolerance)
  )

  def episode_progress(stage, fraction, message):
    report(stage, 0.05 + 0.85 * fraction, message)

  recorder, video_note = None, "video not requested"
  if video:
    try:
      probe = EpisodeSim(obj, np.asarray(start, float), config, np.random.default_rng(0))
      recorder = _Recorder(probe.model)
      video_note = ""
    except Exception as error:  # no GL context (headless CI): skip silently
      recorder, video_note = None, f"no GL backend, video skipped: {error!r}"
  result = run_episode(
    obj,
    start,
    goal,
    config,
    seed=seed,
    object_id=object,
    progress=episode_progress,
    frame_hook=recorder,
  )
  report("save", 0.92, "writing the footprint plot and the poke log")
  plot_path = plot_footprints(obj, result, out / "footprints.png")
  log_path = None
  if result.log is not None:
    log_path = str(save_log(result.log, out / "poke_log.csv", overwrite=True))
  video_path = None
  if recorder is not None and recorder.frames:
    report("render", 0.95, f"saving {len(recorder.frames)} frames")
    video_path = str(out / "frames.npz")
    np.savez_compressed(video_path, frames=np.array(recorder.frames), fps=30)
  v = result.violations
  report(
    "done",
    1.0,
    f"final error {result.final_error[0] * 1e3:.1f} mm, {result.final_error[1]:.3f} rad",
  )
  return DemoResult(
    rows=[r.row() for r in result.pokes],
    final_error=tuple(float(x) for x in result.final_error),
    success=result.success,
    wall_time=time.perf_counter() - t0,
    sim_time=result.sim_time,
    plot_path=plot_path,
    log_path=log_path,
    video=video_path,
    video_note=video_note,
    violations=dataclasses.asdict(v),
    notes=list(result.notes),
    episode=result,
  )
