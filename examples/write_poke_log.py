"""Write a poke log from your own robot's measurements, then identify friction from it.

A robot usually measures in the world (table) frame: the camera gives the
object's pose (x, y, theta) before and after each poke, the tool tip's
position at contact gives the contact point, the force sensor's integrated
force gives the impulse, the encoders give the tool velocity just before
contact. A poke log wants the contact point, impulse and tool velocity in the
object's body frame at the pose before the poke (origin at the CoM, x along
the object's length), so this script rotates them there.

The numbers below are the three pokes of `examples/box1_demo/poke_log.csv`
(a `jaxpoke demo` run), written out in the world frame as a robot would
record them. Replace them with your own.

  python examples/write_poke_log.py out/my_pokes.csv
  jaxpoke identify out/my_pokes.csv --object box1
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

from jaxpoke.logs import PokeLog, save_log

# One dict per poke, world frame, SI units (m, rad, s, N s, m/s, kg).
MEASURED = [
  dict(
    time=6.206,  # [s] when the tool touched
    pose_before=(0.4498, -0.1000, -0.0002),  # [m, m, rad] camera, object at rest
    pose_after=(0.4802, 0.0192, 0.5986),  # [m, m, rad] camera, object at rest again
    contact=(0.4857, -0.1995),  # [m] tool tip at first contact
    impulse=(0.0424, 0.1691),  # [N s] integrated contact force on the object
    tool_velocity=(0.246, 1.240),  # [m/s] tool tip just before contact
    directional_mass=4.37,  # [kg] the arm's effective mass along the impulse (eq. 15)
  ),
  dict(
    time=14.032,
    pose_before=(0.4802, 0.0192, 0.5986),
    pose_after=(0.4912, 0.0070, 0.6378),
    contact=(0.3951, 0.0816),
    impulse=(0.0447, -0.0532),
    tool_velocity=(0.219, -0.263),
    directional_mass=4.42,
  ),
  dict(
    time=22.557,
    pose_before=(0.4912, 0.0070, 0.6378),
    pose_after=(0.5989, 0.1000, 0.8034),
    contact=(0.4091, -0.0812),
    impulse=(0.1551, 0.1349),
    tool_velocity=(0.679, 0.590),
    directional_mass=4.85,
  ),
]


def to_body(pose: np.ndarray, vectors: np.ndarray) -> np.ndarray:
  """World-frame vectors (N, 2) rotated into the body frames of poses (N, 3)."""
  c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
  x, y = vectors[:, 0], vectors[:, 1]
  return np.stack([c * x + s * y, -s * x + c * y], axis=1)


def poke_log(measured: list[dict], object_id: str) -> PokeLog:
  """A validated PokeLog of world-frame measurements (raises jaxpoke.logs.LogError)."""
  column = lambda key: np.array([m[key] for m in measured], dtype=float)
  before = column("pose_before")
  return PokeLog.from_arrays(
    object_id=[object_id] * len(measured),
    timestamp=column("time"),
    pose_before=before,
    pose_after=column("pose_after"),
    # A point is moved to the CoM before it is rotated; impulses and velocities are only rotated.
    contact_point=to_body(before, column("contact") - before[:, :2]),
    impulse=to_body(before, column("impulse")),
    tool_velocity=to_body(before, column("tool_velocity")),
    directional_mass=column("directional_mass"),
    meta=dict(robot="my robot", camera="30 Hz, 96 frames averaged at rest"),
  )


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("out", help="the log to write (.csv, or .npz)")
  parser.add_argument("--object-id", default="box1", help="the object's name in the log")
  parser.add_argument("--overwrite", action="store_true", help="replace an existing log")
  args = parser.parse_args()
  pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
  try:
    path = save_log(poke_log(MEASURED, args.object_id), args.out, overwrite=args.overwrite)
  except FileExistsError:
    raise SystemExit(f"error: {args.out} exists; pass --overwrite to replace it") from None
  except ValueError as error:  # jaxpoke.logs.LogError names the column and the rows
    raise SystemExit(f"error: {error}") from None
  print(f"wrote {len(MEASURED)} pokes to {path}")


if __name__ == "__main__":
  main()
