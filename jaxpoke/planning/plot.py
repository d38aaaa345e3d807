"""Figures of a plan, in the style of the paper's Fig. 7-10 (matplotlib, Agg)."""

from __future__ import annotations

import numpy as np

from jaxpoke.objects import PlanarObject


def _footprint(obj: PlanarObject, pose) -> np.ndarray:
  contour = np.asarray(obj.contour, dtype=float)
  x, y, theta = (float(v) for v in pose)
  c, s = np.cos(theta), np.sin(theta)
  world = contour @ np.array([[c, s], [-s, c]]) + np.array([x, y])
  return np.concatenate([world, world[:1]])


def plot_plan(obj: PlanarObject, plan, goal, path: str | None = None, workspace=None,
              executed=None, title: str | None = None, ax=None):
  """Draws a plan: footprints at every rest pose, the goal, pokes and impulses.

  Args:
    obj: the object.
    plan: a single `Plan` (no batch dimension).
    goal: (3,) [m, m, rad] goal pose, drawn dashed.
    path: PNG file to write (None: do not save).
    workspace: optional workspace with `signed_distance`, shaded in the view.
    executed: optional (K + 1, 3) poses, e.g. executed in MuJoCo, drawn dotted.
    title: the axes title (default: k and the predicted errors).
    ax: axes to draw into (default: a new figure).

  Returns:
    The matplotlib figure.
  """
  import matplotlib
  if ax is None:
    matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  k = int(plan.k)
  poses = np.asarray(plan.poses)[: k + 1]
  world_points = np.asarray(plan.world_points)[:k]
  impulses = np.asarray(plan.impulses)[:k]
  if ax is None:
    fig, ax = plt.subplots(figsize=(6, 6))
  else:
    fig = ax.figure
  colours = plt.cm.viridis(np.linspace(0.0, 0.85, k + 1))
  everything = [poses[:, :2], np.asarray(goal, dtype=float)[None, :2]]
  for i, pose in enumerate(poses):
    fp = _footprint(obj, pose)
    everything.append(fp)
    ax.fill(fp[:, 0], fp[:, 1], color=colours[i], alpha=0.15 if i else 0.25)
    ax.plot(fp[:, 0], fp[:, 1], color=colours[i], lw=1.5,
            label="start" if i == 0 else f"after poke {i}")
    ax.plot(*pose[:2], "o", color=colours[i], ms=3)
  goal_fp = _footprint(obj, goal)
  ax.plot(goal_fp[:, 0], goal_fp[:, 1], "k--", lw=1.5, label="goal")
  ax.plot(*np.asarray(goal, dtype=float)[:2], "k+", ms=10)
  if executed is not None:
    executed = np.asarray(executed, dtype=float)[: k + 1]
    for pose in executed[1:]:
      fp = _footprint(obj, pose)
      ax.plot(fp[:, 0], fp[:, 1], color="tab:red", ls=":", lw=1.2)
    ax.plot([], [], color="tab:red", ls=":", label="executed")
  # Impulse arrows in the world, drawn to a common length scale.
  scale = 0.08 / max(float(np.max(np.linalg.norm(impulses, axis=-1), initial=0.0)), 1e-9)
  for i in range(k):
    c, s = np.cos(poses[i, 2]), np.sin(poses[i, 2])
    world_impulse = np.array([c * impulses[i, 0] - s * impulses[i, 1],
                              s * impulses[i, 0] + c * impulses[i, 1]]) * scale
    tail = world_points[i] - world_impulse
    ax.annotate("", xy=world_points[i], xytext=tail,
                arrowprops=dict(arrowstyle="-|>", color="tab:red", lw=1.5))
    ax.plot(*world_points[i], "o", color="tab:red", ms=4)
    ax.text(*tail, f"{i + 1}", color="tab:red", fontsize=9, ha="center", va="center")
  pts = np.concatenate(everything)
  lo, hi = pts.min(0) - 0.1, pts.max(0) + 0.1
  if workspace is not None:
    import jax.numpy as jnp
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 200), np.linspace(lo[1], hi[1], 200))
    sd = np.asarray(workspace.signed_distance(jnp.stack([gx, gy], -1)))
    ax.contourf(gx, gy, sd, levels=[-1e9, 0.0], colors=["tab:blue"], alpha=0.08)
    ax.contour(gx, gy, sd, levels=[0.0], colors=["tab:blue"], linewidths=0.8)
  ax.set_xlim(lo[0], hi[0])
  ax.set_ylim(lo[1], hi[1])
  ax.set_aspect("equal")
  ax.set_xlabel("x [m]")
  ax.set_ylabel("y [m]")
  if title is None:
    title = (f"{k} poke(s): {float(plan.translation_error) * 1e3:.2f} mm, "
             f"{float(plan.rotation_error):.4f} rad predicted")
  ax.set_title(title)
  ax.legend(loc="best", fontsize=8)
  if path is not None:
    fig.savefig(path, dpi=120, bbox_inches="tight")
  return fig
