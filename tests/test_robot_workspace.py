"""Workspace pytrees (closed-form references, jit/vmap/grad) and the reachable-workspace map."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpoke.robot import workspace_map
from jaxpoke.robot.ik import poking_ik
from jaxpoke.robot.workspace_map import radial_solutions, workspace_maps
from jaxpoke.workspace import AnnulusSector, GridWorkspace

_SDF_TOLERANCE = 0.01  # [m] grid SDF vs the exact disk distance (1 cm grid)


def test_annulus_sector_closed_form_and_gradients():
  ws = AnnulusSector()
  pts = jnp.array([[0.5, 0.0], [0.2, 0.0], [0.8, 0.0], [0.0, 0.0], [-0.5, 0.0], [0.0, 0.5]])
  sd = ws.signed_distance(pts)
  np.testing.assert_allclose(sd[:3], [-0.2, 0.1, 0.05], atol=1e-6)
  assert sd[4] > 0 and bool(ws.contains(pts[0])) and not bool(ws.contains(pts[4]))
  grads = jax.jit(jax.vmap(jax.grad(ws.signed_distance)))(pts)
  assert np.all(np.isfinite(grads))
  np.testing.assert_allclose(grads[0], [-1.0, 0.0], atol=1e-6)
  # A pytree: leaves can be vmapped over.
  radii = jax.vmap(lambda r: AnnulusSector(r_max=r).signed_distance(jnp.array([0.7, 0.0])))(
    jnp.array([0.6, 0.8])
  )
  np.testing.assert_allclose(radii, [0.1, -0.1], atol=1e-6)


def test_grid_workspace_matches_disk_sdf_and_is_differentiable():
  res, radius = 0.01, 0.3
  axis = np.arange(-0.5, 0.5 + 1e-9, res)
  gx, gy = np.meshgrid(axis, axis, indexing="ij")
  ws = GridWorkspace.from_occupancy(np.hypot(gx, gy) <= radius, (-0.5, -0.5), res)
  rng = np.random.default_rng(0)
  pts = rng.uniform(-0.45, 0.45, size=(200, 2))
  exact = np.hypot(pts[:, 0], pts[:, 1]) - radius
  np.testing.assert_allclose(ws.signed_distance(jnp.asarray(pts)), exact, atol=_SDF_TOLERANCE)
  far = jnp.array([[2.0, 0.0], [0.0, 0.0], [0.5, 0.5], [-3.0, 1.0]])
  sd = jax.jit(ws.signed_distance)(far)
  assert sd[0] == pytest.approx(1.7, abs=_SDF_TOLERANCE)
  grads = jax.vmap(jax.grad(ws.signed_distance))(far)
  assert np.all(np.isfinite(grads))
  np.testing.assert_allclose(grads[0], [1.0, 0.0], atol=1e-3)
  with pytest.raises(ValueError, match="empty"):
    GridWorkspace.from_occupancy(np.zeros((4, 4), bool), (0, 0), 0.01)


def test_workspace_map_agrees_with_ik():
  sol = radial_solutions(
    0.1, r_min=0.2, r_max=1.0, radial_step=0.02, num_directions=8, num_seeds=6, iterations=40
  )
  maps = workspace_maps(0.9, 0.28, 0.5, solutions=sol, resolution=0.02, extent=1.4)
  assert maps.pokable_mask[maps.reachable_mask].all()
  assert maps.pokable_mask.sum() > maps.reachable_mask.sum()
  # A point the IK reaches is in W; a point beyond the arm's reach is not.
  poking_ik((0.5, 0.0, 0.1), (1.0, 0.0))
  assert bool(maps.reachable.contains(jnp.array([0.5, 0.0])))
  assert not bool(maps.reachable.contains(jnp.array([1.3, 0.0])))
  # The extended region reaches beyond W by at most the largest slide.
  assert not bool(maps.pokable.contains(jnp.array([1.0 + maps.max_slide.max() + 0.1, 0.0])))


def test_radial_solutions_are_kept_on_disk_and_read_back(tmp_path, monkeypatch):
  monkeypatch.setenv("JAXPOKE_CACHE_DIR", str(tmp_path))
  workspace_map.cached_radial_solutions.cache_clear()
  try:
    computed = workspace_map.cached_radial_solutions(7)
    files = list((tmp_path / "radial").glob("radial_z7_*.npz"))
    assert len(files) == 1 and not list((tmp_path / "radial").glob("*.tmp.npz"))
    workspace_map.cached_radial_solutions.cache_clear()
    loaded = workspace_map.cached_radial_solutions(7)  # from the file this time
    assert loaded is not computed and loaded.z == computed.z == 0.07
    for field in ("radii", "directions", "q", "valid", "directional_mass", "max_speed", "margin"):
      np.testing.assert_array_equal(getattr(loaded, field), getattr(computed, field))
    point, direction = np.array([0.5, 0.1, 0.07]), np.array([1.0, 0.0])
    np.testing.assert_array_equal(loaded.seeds_for(point, direction),
                                  computed.seeds_for(point, direction))
    # A corrupt file is recomputed, not trusted.
    files[0].write_bytes(b"not an npz")
    workspace_map.cached_radial_solutions.cache_clear()
    again = workspace_map.cached_radial_solutions(7)
    np.testing.assert_array_equal(again.q, computed.q)
  finally:
    workspace_map.cached_radial_solutions.cache_clear()


def test_the_impulse_space_is_kept_on_disk_and_read_back(tmp_path, monkeypatch):
  monkeypatch.setenv("JAXPOKE_CACHE_DIR", str(tmp_path))
  workspace_map.cached_impulse_space.cache_clear()
  try:
    computed = workspace_map.cached_impulse_space(0.11, 3.5, 100)
    (path,) = (tmp_path / "radial").glob("impulse_space_z100_*.npz")
    workspace_map.cached_impulse_space.cache_clear()
    loaded = workspace_map.cached_impulse_space(0.11, 3.5, 100)  # from the file this time
    assert loaded is not computed
    for field in ("center", "values", "radius0", "radius_step", "restitution",
                  "directional_mass"):
      np.testing.assert_array_equal(np.asarray(getattr(loaded, field)),
                                    np.asarray(getattr(computed, field)))
    assert "_0.11_3.5_" in path.name  # the impact model is in the key
    # A file cut short is recomputed.
    path.write_bytes(path.read_bytes()[:100])
    workspace_map.cached_impulse_space.cache_clear()
    again = workspace_map.cached_impulse_space(0.11, 3.5, 100)
    np.testing.assert_array_equal(np.asarray(again.values), np.asarray(computed.values))
  finally:
    workspace_map.cached_impulse_space.cache_clear()
