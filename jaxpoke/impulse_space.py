"""The robot's impulse space on the table (eq. 16, 28) as a frozen JAX pytree.

The impulses a robot delivers follow from the tool velocities it reaches and
the impact model (jaxpoke.impact.tool_velocity_for_impulse, with the space's
restitution and directional mass). `ImpulseSpace.max_speed(xy, direction)`:
the largest tool speed [m/s] at the world table point xy (..., 2) [m] moving
along the world direction angle (...,) [rad], with the launch point behind it
reachable; 0 where the arm cannot poke that way at all. A Panda pokes
diagonally outward almost everywhere, towards its base only close in (radius
< 0.45 m at a 0.08 m tool height) and hardly straight outward near its base,
so a planner that knows only a region of poke points plans pokes the arm
cannot make.

The table is sampled in the base's polar frame: radius r, azimuth a of the
point, and the direction relative to the radial ray, psi = direction - a
(joint 1 turns the arm about the base axis, so the arm's ability depends on
r and psi, and on a only through joint 1's range). Trilinear interpolation,
periodic in a and psi; zero beyond the sampled radii. Pure jnp: jit, vmap and
grad (the gradient is finite everywhere, the value piecewise linear).

Built on the host from the robot model by
`jaxpoke.robot.workspace_map.impulse_space`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ImpulseSpace:
  """Largest tool speed on an (r, a, psi) grid, and the impact model's parameters.

  center: (2,) [m] the base axis on the table.
  radius0, radius_step: [m] radius of values[0] and the radial spacing.
  values: (R, A, P) [m/s]; values[i, j, k] at radius0 + i radius_step,
    azimuth -pi + 2 pi j / A, relative direction 2 pi k / P; >= 0.
  restitution: e_r of the impact model [-].
  directional_mass: lambda [kg] of the impact model (the Panda's is 2-10 kg
    over its poking configurations; the paper measured about 3.5 kg).
  """

  center: jax.Array
  radius0: float | jax.Array
  radius_step: float | jax.Array
  values: jax.Array
  restitution: float | jax.Array = 0.0
  directional_mass: float | jax.Array = 3.5

  def __post_init__(self):
    # Host-side checks only (inside jit the leaves are tracers).
    values = self.values
    if isinstance(values, np.ndarray):
      if values.ndim != 3 or np.any(~np.isfinite(values)) or np.any(values < 0):
        raise ValueError(
          f"values must be a finite (R, A, P) array of speeds >= 0 [m/s], got shape "
          f"{values.shape} with {int(np.sum(~np.isfinite(values)))} non-finite entries"
        )
    for name in ("radius0", "radius_step", "restitution", "directional_mass"):
      value = getattr(self, name)
      if isinstance(value, (int, float)) and not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    if isinstance(self.radius_step, (int, float)) and not self.radius_step > 0:
      raise ValueError(f"radius_step must be > 0 [m], got {self.radius_step}")
    if isinstance(self.radius0, (int, float)) and self.radius0 < 0:
      raise ValueError(f"radius0 must be >= 0 [m], got {self.radius0}")
    if isinstance(self.restitution, (int, float)) and not 0 <= self.restitution <= 1:
      raise ValueError(f"restitution must be in [0, 1], got {self.restitution}")
    if isinstance(self.directional_mass, (int, float)) and not self.directional_mass > 0:
      raise ValueError(f"directional_mass must be > 0 [kg], got {self.directional_mass}")

  @property
  def shape(self):
    return self.values.shape

  def max_speed(self, xy, direction):
    """xy (..., 2) [m], direction (...,) [rad] world angle -> (...,) [m/s] >= 0."""
    xy = jnp.asarray(xy)
    rel = xy - jnp.asarray(self.center)
    squared = jnp.sum(rel * rel, -1)
    positive = squared > 0
    r = jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)
    # atan2 has no gradient at the origin: evaluate it at a dummy point there.
    azimuth = jnp.arctan2(
      jnp.where(positive, rel[..., 1], 0.0), jnp.where(positive, rel[..., 0], 1.0)
    )
    psi = jnp.asarray(direction) - azimuth
    nr, na, npsi = self.values.shape
    # Radial index with one zero sample padded on either side: outside the
    # sampled radii the arm delivers nothing.
    grid = jnp.pad(jnp.asarray(self.values), ((1, 1), (0, 0), (0, 0)))
    fr = jnp.clip((r - self.radius0) / self.radius_step + 1.0, 0.0, nr + 1.0)
    fa = jnp.mod(azimuth + jnp.pi, 2 * jnp.pi) * (na / (2 * jnp.pi))
    fp = jnp.mod(psi, 2 * jnp.pi) * (npsi / (2 * jnp.pi))
    i0 = jnp.clip(jnp.floor(fr), 0, nr).astype(jnp.int32)
    j0 = jnp.floor(fa).astype(jnp.int32)
    k0 = jnp.floor(fp).astype(jnp.int32)
    tr, ta, tp = fr - i0, fa - j0, fp - k0
    j0, k0 = j0 % na, k0 % npsi
    j1, k1 = (j0 + 1) % na, (k0 + 1) % npsi
    i1 = i0 + 1

    def lerp_psi(i, j):
      return (1 - tp) * grid[i, j, k0] + tp * grid[i, j, k1]

    def lerp_a(i):
      return (1 - ta) * lerp_psi(i, j0) + ta * lerp_psi(i, j1)

    return (1 - tr) * lerp_a(i0) + tr * lerp_a(i1)

  def peak(self) -> float:
    """The largest tool speed anywhere [m/s] (host-side)."""
    return float(np.max(np.asarray(self.values)))

  def without(self, xy, direction) -> "ImpulseSpace":
    """A copy where the arm cannot poke at the world point xy (2,) [m] along the
    world direction angle [rad]: the grid samples around it set to zero
    (host-side).

    The space is sampled 2 cm and 10 degrees apart, so near the edge of what
    the arm reaches it interpolates a speed where IK finds no launch point; an
    episode that met such a poke excludes it from its replans (same shape:
    the compiled planner is reused)."""
    xy = np.asarray(xy, float)
    if xy.shape != (2,) or not np.all(np.isfinite(xy)) or not np.isfinite(direction):
      raise ValueError(f"without needs a finite (2,) point [m] and angle [rad], got {xy}, "
                       f"{direction!r}")
    values = np.array(self.values, copy=True)
    nr, na, npsi = values.shape
    rel = xy - np.asarray(self.center, float)
    r = float(np.hypot(*rel))
    azimuth = float(np.arctan2(rel[1], rel[0]))
    fr = (r - float(self.radius0)) / float(self.radius_step)
    if not -1 < fr < nr:
      return self  # outside the sampled radii the space is zero already
    fa = ((azimuth + np.pi) % (2 * np.pi)) * na / (2 * np.pi)
    fp = ((float(direction) - azimuth) % (2 * np.pi)) * npsi / (2 * np.pi)
    rows = [i for i in (int(np.floor(fr)), int(np.floor(fr)) + 1) if 0 <= i < nr]
    for i in rows:
      for j in (int(np.floor(fa)) % na, (int(np.floor(fa)) + 1) % na):
        for k in (int(np.floor(fp)) % npsi, (int(np.floor(fp)) + 1) % npsi):
          values[i, j, k] = 0.0
    return dataclasses.replace(self, values=values.astype(np.asarray(self.values).dtype))
