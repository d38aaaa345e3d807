"""Reachable and reachable-by-poking workspaces on the table (paper Sec. III-C.1, Fig. 2).

Symmetry used: joint 1 turns the whole arm about the vertical base axis, so a
configuration that pokes the point (r, 0, z) along the relative direction psi
also pokes (r cos t, r sin t, z) along psi + t with q1 + t, as long as q1 + t
stays in joint 1's range. We therefore solve the poking IK only on a radial
line (radii x relative directions x random seeds, one numpy batch) and sweep
joint 1 analytically over the table grid.

W (reachable): grid cells where the tool-tip centre can be at height z with
the tool axis horizontal, in at least one of the sampled directions, within
joint limits and clear of the table and the base (`clear_of_table_and_base`,
a coarse check on joint origins, not a link-by-link collision test).

Extended (reachable by poking): from each reachable cell and direction, the
best sampled configuration gives the largest impulse (limits.max_speed_along,
eq. 15), hence the object speed v = impulse / m and the slide distance
v^2 / (2 g mu_d); the union of W and these slide segments. The poked point is
taken to move with the object (pure translation, no spin).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import pathlib

import numpy as np

from jaxpoke.cache import cache_dir, read_arrays, write_arrays
from jaxpoke.impulse_space import ImpulseSpace
from jaxpoke.objects import GRAVITY
from jaxpoke.robot import dynamics, ik, kinematics, model
from jaxpoke.robot.ik import POSITION_TOLERANCE, AXIS_TOLERANCE, limit_margin, solve_batch
from jaxpoke.robot.kinematics import tool_kinematics
from jaxpoke.robot.limits import max_speed_along
from jaxpoke.robot.model import LIMIT_SAFETY, Q_MAX, Q_MIN, default_panda
from jaxpoke.robot.trajectory import launch_distance_for
from jaxpoke.workspace import GridWorkspace

TABLE_CLEARANCE = 0.05  # [m] min height of joint origins 2..6 (link capsule radius ~0.06)
# Keep-out cylinder around the base (link0 + link1 capsules, radius 0.07 + margin) [m].
BASE_CLEARANCE_RADIUS = 0.15
BASE_CLEARANCE_HEIGHT = 0.30


def clear_of_table_and_base(origins: np.ndarray, tip: np.ndarray) -> np.ndarray:
  """(N,) bool: coarse collision check of a batch with the table and the robot base.

  origins: (N, 7, 3) [m] joint origins; tip: (N, 3) [m]. Joint origins 2..6
  must be TABLE_CLEARANCE above z = 0, and joint origins 4..7 and the tip
  outside the base cylinder (BASE_CLEARANCE_RADIUS, up to BASE_CLEARANCE_HEIGHT).
  """
  above_table = np.all(origins[:, 1:6, 2] >= TABLE_CLEARANCE, axis=1)
  points = np.concatenate([origins[:, 3:], tip[:, None]], axis=1)
  near_base = (np.hypot(points[..., 0], points[..., 1]) < BASE_CLEARANCE_RADIUS) & (
    points[..., 2] < BASE_CLEARANCE_HEIGHT
  )
  return above_table & ~near_base.any(axis=1)


@dataclasses.dataclass(frozen=True)
class RadialSolutions:
  """Poking-IK solutions on the radial line y = 0 at tool height z.

  radii: (R,) [m]; directions: (P,) [rad] relative poke directions psi
  (world direction when the point is at azimuth 0).
  q: (R, P, K, 7) [rad]; valid: (R, P, K) bool (converged, clear of the table);
  directional_mass: (R, P, K) [kg]; max_speed: (R, P, K) [m/s] largest V^-
  within LIMIT_SAFETY * joint velocity limits; margin: (R, P, K) [-].
  """

  z: float
  radii: np.ndarray
  directions: np.ndarray
  q: np.ndarray
  valid: np.ndarray
  directional_mass: np.ndarray
  max_speed: np.ndarray
  margin: np.ndarray

  def seeds_for(self, point, direction, count: int = 4) -> np.ndarray:
    """(<= count, 7) [rad] seeds for poking `point` (3,) along `direction` (2,)/(3,).

    Rotates the stored solutions at the nearest radius and relative direction
    by the point's azimuth (joint 1), keeps those inside joint 1's range and
    returns them by decreasing joint-limit margin. May be empty.
    """
    point = np.asarray(point, dtype=float)
    azimuth = np.arctan2(point[1], point[0])
    relative = np.arctan2(direction[1], direction[0]) - azimuth
    radius = np.hypot(point[0], point[1])
    ri = min(
      max(round(float((radius - self.radii[0]) / (self.radii[1] - self.radii[0]))), 0),
      len(self.radii) - 1,
    )
    step = self.directions[1] - self.directions[0]
    position = float(np.mod(relative - self.directions[0], 2 * np.pi) / step)
    nearest = round(position) % len(self.directions)
    second = (math.floor(position) + math.ceil(position) - nearest) % len(self.directions)
    candidates = []
    q_low, q_high = float(Q_MIN[0]), float(Q_MAX[0])
    # Nearest sample first, then the other bracketing direction and neighbouring radii.
    for rank, (dr, pj) in enumerate(
      [(0, nearest), (0, second), (-1, nearest), (1, nearest), (-1, second), (1, second)]
    ):
      r = ri + dr
      if not 0 <= r < len(self.radii):
        continue
      qs, first_joint, neg_margin = self._valid_at(r, pj)
      for i, q0 in enumerate(first_joint):
        q0 = q0 + azimuth
        if q_low <= q0 <= q_high:
          candidates.append((rank, neg_margin[i], qs[i], q0))
    candidates.sort(key=lambda c: (c[0], c[1]))
    if not candidates:
      return np.empty((0, 7))
    seeds = np.array([c[2] for c in candidates[:count]])
    seeds[:, 0] = [c[3] for c in candidates[:count]]
    return seeds

  def _valid_at(self, r: int, pj: int):
    """(valid q (m, 7), their q1 as floats, their -margin as floats) at (r, pj), cached."""
    cache = self.__dict__.get("_seed_cache")
    if cache is None:
      cache = {}
      object.__setattr__(self, "_seed_cache", cache)
    entry = cache.get((r, pj))
    if entry is None:
      ks = np.flatnonzero(self.valid[r, pj])
      qs = self.q[r, pj, ks]
      entry = (qs, qs[:, 0].tolist(), (-self.margin[r, pj, ks]).tolist())
      cache[(r, pj)] = entry
    return entry


def radial_solutions(
  z: float = 0.1,
  *,
  r_min: float = 0.2,
  r_max: float = 1.0,
  radial_step: float = 0.01,
  num_directions: int = 12,
  num_seeds: int = 8,
  iterations: int = 50,
  polish_iterations: int = 10,
  seed: int = 0,
  velocity_scale: float = LIMIT_SAFETY,
) -> RadialSolutions:
  """Solves poking IK at (r, 0, z) for every radius and relative direction (one batch)."""
  panda = default_panda()
  rng = np.random.default_rng(seed)
  radii = np.arange(r_min, r_max + 0.5 * radial_step, radial_step)
  directions = np.arange(num_directions) * 2 * np.pi / num_directions
  shape = (len(radii), num_directions, num_seeds)
  rr, pp, _ = np.meshgrid(radii, directions, np.arange(num_seeds), indexing="ij")
  points = np.stack([rr.ravel(), np.zeros(rr.size), np.full(rr.size, z)], axis=1)
  dirs = np.stack([np.cos(pp.ravel()), np.sin(pp.ravel()), np.zeros(rr.size)], axis=1)
  seeds = rng.uniform(Q_MIN, Q_MAX, size=(rr.size, 7))
  seeds[:, 0] = np.clip(rng.normal(0.0, 0.5, rr.size), Q_MIN[0], Q_MAX[0])
  q, pos_err, ang_err = solve_batch(
    points, dirs, seeds, iterations=iterations, polish_iterations=polish_iterations, panda=panda
  )
  tip, _, jac_pos, _, origins = tool_kinematics(q)
  valid = (
    (pos_err <= POSITION_TOLERANCE)
    & (ang_err <= AXIS_TOLERANCE)
    & clear_of_table_and_base(origins, tip)
  )
  lam = np.zeros(rr.size)
  max_speed = np.zeros(rr.size)
  for n in np.flatnonzero(valid):
    jac = jac_pos[n]
    inverse_lambda = jac @ np.linalg.solve(dynamics.mass_matrix(q[n], panda), jac.T)
    lam[n] = dirs[n] @ np.linalg.solve(inverse_lambda, np.eye(3)) @ dirs[n]
    per_speed = np.linalg.pinv(jac) @ dirs[n]
    max_speed[n] = max_speed_along(per_speed, velocity_scale)[0]
  return RadialSolutions(
    z,
    radii,
    directions,
    q.reshape(*shape, 7),
    valid.reshape(shape),
    lam.reshape(shape),
    max_speed.reshape(shape),
    limit_margin(q).reshape(shape),
  )


# Every height an episode's waypoints use (poke heights, transit heights and
# their raises, raised midpoints of split moves) has its entry, about 0.5 MB
# and 2.3 s to compute: with 8 entries a Box 1 episode recomputed 8 of them.
@functools.lru_cache(maxsize=64)
def cached_radial_solutions(z_cm: int) -> RadialSolutions:
  """RadialSolutions at height z_cm / 100 m with default settings, computed once
  per process and kept on disk (`radial_cache_dir`) for the next one: a fresh
  process's first episode spent about 25 s computing 10-12 heights."""
  path = radial_cache_dir() / f"radial_z{int(z_cm)}_{_radial_cache_key()}.npz"
  stored = read_arrays(path)
  if stored is not None and all(f in stored for f in ("z",) + _RADIAL_ARRAYS):
    return RadialSolutions(float(stored["z"]), *(stored[f] for f in _RADIAL_ARRAYS))
  solutions = radial_solutions(z_cm / 100.0)
  write_arrays(path, dict(z=np.asarray(solutions.z),
                          **{f: getattr(solutions, f) for f in _RADIAL_ARRAYS}))
  return solutions


_RADIAL_ARRAYS = ("radii", "directions", "q", "valid", "directional_mass", "max_speed", "margin")


def radial_cache_dir() -> pathlib.Path:
  """Where cached_radial_solutions keeps its tables: `jaxpoke.cache.cache_dir()` /
  "radial". Safe to delete."""
  return cache_dir() / "radial"


@functools.cache
def _radial_cache_key() -> str:
  """Hash of what the tables depend on: the robot model and the solver's code."""
  digest = hashlib.sha256()
  for source in (model.PANDA_XML, pathlib.Path(__file__), pathlib.Path(ik.__file__),
                 pathlib.Path(kinematics.__file__), pathlib.Path(model.__file__)):
    digest.update(pathlib.Path(source).read_bytes())
  return digest.hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class WorkspaceMaps:
  """reachable: W; pokable: W plus slide segments (both GridWorkspace on the same grid).

  reachable_mask, pokable_mask: (nx, ny) bool; max_slide: (nx, ny) [m] largest
  slide distance started from each reachable cell (0 elsewhere).
  """

  reachable: GridWorkspace
  pokable: GridWorkspace
  reachable_mask: np.ndarray
  pokable_mask: np.ndarray
  max_slide: np.ndarray
  origin: np.ndarray
  resolution: float


def workspace_maps(
  object_mass: float,
  kinetic_friction: float,
  restitution: float,
  *,
  z: float = 0.1,
  resolution: float = 0.01,
  extent: float = 1.6,
  solutions: RadialSolutions | None = None,
) -> WorkspaceMaps:
  """W and the reachable-by-poking region at tool height z [m] on a square grid.

  object_mass [kg], kinetic_friction mu_d [-], restitution e_r in [0, 1].
  The grid covers [-extent, extent]^2 [m] at `resolution` [m].
  """
  if object_mass <= 0 or kinetic_friction <= 0 or not 0 <= restitution <= 1:
    raise ValueError(
      "need object_mass > 0 kg, kinetic_friction > 0, restitution in [0, 1]; "
      f"got {object_mass}, {kinetic_friction}, {restitution}"
    )
  sol = radial_solutions(z) if solutions is None else solutions
  # Object speed after impact: v = iota / m = V^- (1 + e_r) lambda / (m + lambda), eq. (15).
  object_speed = (
    sol.max_speed * (1 + restitution) * sol.directional_mass / (object_mass + sol.directional_mass)
  )
  slide = np.where(sol.valid, object_speed**2 / (2 * GRAVITY * kinetic_friction), -1.0)

  n = int(round(2 * extent / resolution)) + 1
  origin = np.array([-extent, -extent])
  axis = origin[0] + resolution * np.arange(n)
  gx, gy = np.meshgrid(axis, axis, indexing="ij")
  radius = np.hypot(gx, gy)
  azimuth = np.arctan2(gy, gx)
  dr = sol.radii[1] - sol.radii[0]
  ring = np.round((radius - sol.radii[0]) / dr).astype(int)
  reachable = np.zeros((n, n), dtype=bool)
  pokable = np.zeros((n, n), dtype=bool)
  max_slide = np.zeros((n, n))
  q1 = sol.q[..., 0]  # (R, P, K) joint 1 at azimuth 0
  segment_starts, segment_dirs, segment_lengths = [], [], []
  for ri in range(len(sol.radii)):
    cells = np.flatnonzero(ring.ravel() == ri)
    if cells.size == 0 or not sol.valid[ri].any():
      continue
    theta = azimuth.ravel()[cells]
    turned = q1[ri][None] + theta[:, None, None]  # (cells, P, K)
    usable = sol.valid[ri][None] & (turned >= Q_MIN[0]) & (turned <= Q_MAX[0])
    best = np.max(np.where(usable, slide[ri][None], -1.0), axis=2)  # (cells, P)
    hit = best >= 0
    reach = hit.any(axis=1)
    reachable.ravel()[cells[reach]] = True
    max_slide.ravel()[cells[reach]] = best[reach].max(axis=1)
    c, p = np.nonzero(hit)
    starts = np.stack([gx.ravel()[cells[c]], gy.ravel()[cells[c]]], axis=1)
    world = theta[c] + sol.directions[p]
    segment_starts.append(starts)
    segment_dirs.append(np.stack([np.cos(world), np.sin(world)], axis=1))
    segment_lengths.append(best[c, p])
  pokable |= reachable
  if segment_starts:
    starts = np.concatenate(segment_starts)
    dirs = np.concatenate(segment_dirs)
    lengths = np.concatenate(segment_lengths)
    steps = np.arange(0.0, lengths.max() + resolution, 0.7 * resolution)
    for chunk in range(0, len(starts), 20000):  # bounded memory
      s = slice(chunk, chunk + 20000)
      along = np.minimum(steps[None, :], lengths[s, None])  # clamp: endpoint repeats
      pts = starts[s, None, :] + along[..., None] * dirs[s, None, :]
      idx = np.round((pts - origin) / resolution).astype(int).reshape(-1, 2)
      inside = np.all((idx >= 0) & (idx < n), axis=1)
      pokable[idx[inside, 0], idx[inside, 1]] = True
  return WorkspaceMaps(
    GridWorkspace.from_occupancy(reachable, origin, resolution),
    GridWorkspace.from_occupancy(pokable, origin, resolution),
    reachable,
    pokable,
    max_slide,
    origin,
    resolution,
  )


def impulse_space(
  restitution: float,
  directional_mass: float = 3.5,
  *,
  z: float = 0.1,
  num_azimuths: int = 36,
  erode: str | None = "direction",
  solutions: RadialSolutions | None = None,
  velocity_scale: float = LIMIT_SAFETY,
):
  """The robot's impulse space (jaxpoke.impulse_space.ImpulseSpace) at tool height z [m].

  For each radius, azimuth and relative direction of the radial solutions,
  the largest tool speed V^- within `velocity_scale` x the joint and
  Cartesian speed limits over the IK solutions that keep joint 1 in range
  when turned to that azimuth, times the largest fraction of it whose launch
  point (robot.trajectory.launch_distance_for behind the poke point) is
  reachable along the same direction. restitution e_r and directional_mass
  lambda [kg] are the impact model's (stored in the space).
  erode: replace every sample by the minimum over its neighbours along the
    direction ("direction"), also over radius and azimuth ("all"), or not
    (None), so interpolation credits a direction between a feasible sample
    and an infeasible one with less. On 120 random Box 1 pokes at 0.85 of
    the table's speed, plan_poke_motion found 86% feasible without erosion
    and 97% with "all"; "all" left 35% of random problems reachable for the
    planner, None 83%.
  Default solutions: `radial_solutions(z, num_directions=36, radial_step=0.02)`.
  """
  if not (0 <= restitution <= 1 and directional_mass > 0):
    raise ValueError(
      f"need restitution in [0, 1] and directional_mass > 0 kg, got {restitution}, "
      f"{directional_mass}"
    )
  if solutions is None:
    solutions = radial_solutions(
      z, num_directions=36, radial_step=0.02, velocity_scale=velocity_scale
    )
  sol = solutions
  speed = np.where(sol.valid, sol.max_speed, 0.0)  # (R, P, K)
  azimuths = -np.pi + 2 * np.pi * np.arange(num_azimuths) / num_azimuths
  turned = sol.q[..., 0][:, None] + azimuths[None, :, None, None]  # (R, A, P, K)
  in_range = (turned >= Q_MIN[0]) & (turned <= Q_MAX[0])
  usable = np.where(in_range, speed[:, None], 0.0)
  values = usable.max(axis=-1)  # (R, A, P)
  reach = np.any(usable > 0, axis=-1)
  values = values * _launch_fraction(sol, azimuths, reach, values)
  if erode not in ("direction", "all", None):
    raise ValueError(f"erode must be 'direction', 'all' or None, got {erode!r}")
  if erode is not None:
    # Min over the neighbours: in direction (periodic) only, or also in
    # radius and azimuth (periodic).
    spread = (0, 1, 2) if erode == "all" else (1,)
    padded = np.pad(values, ((1, 1), (0, 0), (0, 0)), mode="edge")
    eroded = values.copy()
    for di in spread:
      for da in (-1, 0, 1) if erode == "all" else (0,):
        for dp in (-1, 0, 1):
          shifted = np.roll(padded[di : di + len(sol.radii)], (da, dp), axis=(1, 2))
          eroded = np.minimum(eroded, shifted)
    values = eroded
  return ImpulseSpace(
    center=np.zeros(2),
    radius0=float(sol.radii[0]),
    radius_step=float(sol.radii[1] - sol.radii[0]),
    values=values,
    restitution=float(restitution),
    directional_mass=float(directional_mass),
  )


def _launch_fraction(sol: RadialSolutions, azimuths, reach, speed, levels: int = 10):
  """(R, A, P) largest fraction f in {1, 0.9, .., 0} of each sample's impulse whose
  launch point, launch_distance_for(f V) behind the poke point, is reachable
  along the same direction (nearest sample of `reach`, (R, A, P) bool)."""
  radii, directions = sol.radii, sol.directions
  rr, aa, pp = np.meshgrid(radii, azimuths, directions, indexing="ij")
  world = aa + pp
  point = np.stack([rr * np.cos(aa), rr * np.sin(aa)], -1)
  u = np.stack([np.cos(world), np.sin(world)], -1)
  fraction = np.zeros(reach.shape)
  na, npsi = len(azimuths), len(directions)
  for f in np.linspace(0.1, 1.0, levels):  # increasing: the last reachable f wins
    distance = np.vectorize(launch_distance_for)(f * speed)
    launch = point - distance[..., None] * u
    r = np.hypot(launch[..., 0], launch[..., 1])
    a = np.arctan2(launch[..., 1], launch[..., 0])
    ri = np.round((r - radii[0]) / (radii[1] - radii[0])).astype(int)
    aj = np.round((a + np.pi) / (2 * np.pi) * na).astype(int) % na
    pk = np.round(np.mod(world - a, 2 * np.pi) / (2 * np.pi) * npsi).astype(int) % npsi
    inside = (ri >= 0) & (ri < len(radii))
    ok = inside & reach[np.clip(ri, 0, len(radii) - 1), aj, pk]
    fraction = np.where(ok & reach, f, fraction)
  return fraction


@functools.lru_cache(maxsize=8)
def cached_impulse_space(
  restitution: float, directional_mass: float, z_mm: int, erode: str | None = "direction"
):
  """`impulse_space` at height z_mm / 1000 m, computed once per setting and kept in
  memory and on disk (`radial_cache_dir`): its IK solves cost 4-10 s a process."""
  path = radial_cache_dir() / (f"impulse_space_z{int(z_mm)}_{erode}_{float(restitution)!r}_"
                               f"{float(directional_mass)!r}_{_radial_cache_key()}.npz")
  stored = read_arrays(path)
  if stored is not None and set(stored) == set(_SPACE_FIELDS):
    return ImpulseSpace(center=stored["center"], values=stored["values"],
                        **{f: float(stored[f]) for f in _SPACE_FIELDS[2:]})
  space = impulse_space(restitution, directional_mass, z=z_mm / 1000.0, erode=erode)
  write_arrays(path, {f: np.asarray(getattr(space, f)) for f in _SPACE_FIELDS})
  return space


_SPACE_FIELDS = ("center", "values", "radius0", "radius_step", "restitution", "directional_mass")
