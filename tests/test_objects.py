"""Objects: factories, presets, validation, contour parameterisation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpoke as jp
from jaxpoke.objects import balanced_weights

_TOL = 1e-6


def test_table_i_matches_the_paper():
  # Table I of the paper: m [kg], L, W, H [m].
  paper = {"box1": (0.21, 0.237, 0.199, 0.102), "box2": (0.32, 0.240, 0.145, 0.1),
           "box3": (0.91, 0.31, 0.225, 0.11), "box4": (1.12, 0.349, 0.206, 0.099)}
  for name, (m, length, width, height) in paper.items():
    obj = jp.TABLE_I[name]
    np.testing.assert_allclose(obj.mass, m, rtol=1e-6)
    np.testing.assert_allclose(obj.size, (length, width, height), rtol=1e-6)
    np.testing.assert_allclose(obj.inertia, m * (length**2 + width**2) / 12, rtol=1e-6)
  np.testing.assert_allclose(jp.TABLE_I["cylinder"].mass, 0.39)
  np.testing.assert_allclose(jp.TABLE_I["prism"].mass, 0.41)


def test_support_weights_balance_the_com():
  for obj in list(jp.TABLE_I.values()) + [
      jp.box(0.3, (0.2, 0.1, 0.1), support="uniform", com_offset=(0.03, -0.01)),
      jp.box(0.3, (0.2, 0.1, 0.1), com_offset=(0.03, -0.01)),
      jp.cylinder(0.3, 0.05, 0.1, com_offset=(0.01, 0.0))]:
    w, r = np.asarray(obj.support_weights), np.asarray(obj.support_points)
    assert abs(w.sum() - 1) < _TOL
    assert np.linalg.norm(w @ r) < 1e-6
    assert np.all(w >= 0)


def test_prism_inertia_of_a_square_equals_the_box():
  sq = jp.prism(1.0, [[0, 0], [0.2, 0], [0.2, 0.2], [0, 0.2]], height=0.1)
  bx = jp.box(1.0, (0.2, 0.2, 0.1))
  np.testing.assert_allclose(sq.inertia, bx.inertia, rtol=1e-6)
  np.testing.assert_allclose(np.abs(sq.contour).max(), 0.1, rtol=1e-6)


@pytest.mark.parametrize("kwargs, message", [
    (dict(mass=-1.0), "mass"),
    (dict(mass=float("nan")), "mass"),
    (dict(mass=1.0, mu_d=0.0), "mu_d"),
    (dict(mass=1.0, mu_d=-0.3), "mu_d"),
    (dict(mass=1.0, mu_s=float("nan")), "mu_s"),
    (dict(mass=1.0, size=(0.2, 0.0, 0.1)), "size"),
    (dict(mass=1.0, size=(0.2, 0.1)), "size"),
    (dict(mass=1.0, support=([[0.1, 0.0], [-0.1, 0.0]], [0.7, 0.7])), "sum to 1"),
    (dict(mass=1.0, support=([[0.1, 0.0], [-0.1, 0.0]], [0.8, 0.2])), "balance"),
    (dict(mass=1.0, support=np.zeros((0, 2))), "support points"),
    (dict(mass=1.0, com_offset=(0.5, 0.0)), "com_offset"),
    (dict(mass=1.0, support="rim"), "not available"),
])
def test_box_rejects_bad_input(kwargs, message):
  with pytest.raises(ValueError, match=message):
    jp.box(**kwargs)


def test_prism_rejects_degenerate_and_concave():
  with pytest.raises(ValueError, match="degenerate"):
    jp.prism(1.0, [[0, 0], [1, 0], [2, 0]], height=0.1)
  with pytest.raises(ValueError, match="V >= 3"):
    jp.prism(1.0, [[0, 0], [1, 0]], height=0.1)
  with pytest.raises(ValueError, match="convex"):
    jp.prism(1.0, [[0, 0], [1, 0], [0.2, 0.2], [0, 1]], height=0.1)


def test_tipping_com_is_refused():
  with pytest.raises(ValueError, match="tip|outside"):
    balanced_weights(np.array([[0.1, 0.0], [0.2, 0.0], [0.15, 0.1]]))


def test_contour_points_lie_on_the_contour_with_outward_normals():
  u = jnp.linspace(0, 1, 101, endpoint=False)
  for name, obj in jp.TABLE_I.items():
    point, normal = jp.contour_point(obj, u, corner_margin=0.01)
    assert np.all(np.asarray(jp.on_contour(obj, point, 1e-5))), name
    np.testing.assert_allclose(np.linalg.norm(normal, axis=-1), 1, atol=1e-6)
    # Outward: a step along the normal leaves the object, a step back enters.
    assert np.all(np.asarray(jp.distance_to_contour(obj, point + 1e-3 * normal)) > 0)
    assert np.all(np.asarray(jp.distance_to_contour(obj, point - 1e-3 * normal)) < 0)


def test_contour_keeps_the_corner_margin():
  obj = jp.TABLE_I["box1"]
  point, _ = jp.contour_point(obj, jnp.linspace(0, 1, 400, endpoint=False), 0.02)
  corners = np.asarray(obj.contour)
  d = np.linalg.norm(np.asarray(point)[:, None] - corners[None], axis=-1).min(1)
  assert d.min() >= 0.02 - 1e-6


def test_impulse_angle_is_measured_from_the_inward_normal():
  normal = jnp.array([1.0, 0.0])
  np.testing.assert_allclose(jp.impulse_from_angle(normal, jnp.array(2.0), jnp.array(0.0)),
                             [-2.0, 0.0], atol=1e-6)
  np.testing.assert_allclose(
      jp.impulse_from_angle(normal, jnp.array(1.0), jnp.array(jnp.pi / 2)), [0.0, -1.0],
      atol=1e-6)
  np.testing.assert_allclose(jp.friction_cone_angle(jp.TABLE_I["box1"]), np.arctan(0.4),
                             rtol=1e-6)


def test_objects_are_pytrees_that_vmap_over_mass():
  obj = jp.TABLE_I["box1"]
  masses = jnp.array([0.1, 0.2, 0.4])
  twists = jax.vmap(lambda m: jp.impulse_to_twist(obj.replace(mass=m), jnp.array([0.1, 0.0]),
                                                  jnp.array([-0.2, 0.0])))(masses)
  np.testing.assert_allclose(twists[:, 0], -0.2 / masses, rtol=1e-6)


def test_json_round_trip(tmp_path):
  obj = jp.TABLE_I["prism"]
  again = jp.from_dict(obj.to_dict())
  for a, b in zip(jax.tree.leaves(obj), jax.tree.leaves(again)):
    np.testing.assert_allclose(a, b)
  spec = tmp_path / "obj.json"
  spec.write_text('{"shape": "box", "mass": 0.5, "size": [0.2, 0.1, 0.1], "mu_d": 0.25}')
  loaded = jp.load_object(str(spec))
  np.testing.assert_allclose(loaded.mu_d, 0.25)
  with pytest.raises(ValueError, match="neither a preset"):
    jp.load_object("no_such_box")
  spec.write_text('{"shape": "box", "mass": -1}')
  with pytest.raises(ValueError, match="mass"):
    jp.load_object(str(spec))
