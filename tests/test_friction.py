"""Friction models against closed forms, symmetries and finite differences."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import jaxpoke as jp
from jaxpoke import friction as F

G = jp.GRAVITY
_CLOSED_FORM_RTOL = 1e-3  # integrator against exact pure slides / spins
_GRID_RTOL = 1e-2  # 8 x 8 (or polar) point set against the continuous patch
_FARKAS_EPS = 0.653  # v / (R omega) fixed point of the uniform disk
_FARKAS_TOL = 0.01
_FAST_TOL = 0.01  # fast model against the integrator, share of the slide scale
# The fast model at every slide length and on the poles, same share
# (measured p95 at most 0.23% / 0.39% in travel / turn, long slides of Box 1).
_CELLS_TOL = 5e-3
_HALF_TOL = 1e-3  # float16 cells against float32 cells, same share (measured 2.5e-4)
_FD_RTOL = 2e-3  # gradients against central differences (float64)

BOX = jp.TABLE_I["box1"]
UNIFORM_BOX = jp.box(0.21, (0.237, 0.199, 0.102), support="uniform")
DISK = jp.cylinder(0.4, radius=0.06, height=0.1, support="uniform")


def fine_disk(rings=24, sectors=64):
  """A uniform disk as many equal-area cells, for the Farkas law."""
  radius = 0.06
  edges = radius * np.sqrt(np.arange(rings + 1) / rings)
  pts = []
  for i in range(rings):
    r = (2 / 3) * (edges[i + 1]**3 - edges[i]**3) / (edges[i + 1]**2 - edges[i]**2)
    a = 2 * np.pi * (np.arange(sectors) + 0.5 * (i % 2)) / sectors
    pts.append(r * np.stack([np.cos(a), np.sin(a)], -1))
  # A flat disk: no load transfer, as in Farkas et al.
  return jp.cylinder(0.4, radius=radius, height=0.1, support=np.concatenate(pts),
                     load_transfer=0.0)


# --- closed forms ----------------------------------------------------------


def test_rectangle_arm_closed_form():
  # Physics notes: square a x a has C_f = 0.3826 mu m g a; corners mu m g d / 2.
  sq = jp.box(1.0, (0.2, 0.2, 0.1), support="uniform")
  np.testing.assert_allclose(F.friction_arm(sq), 0.3826 * 0.2, rtol=1e-3)
  np.testing.assert_allclose(F.friction_arm(BOX), math.hypot(0.237, 0.199) / 2, rtol=1e-6)
  np.testing.assert_allclose(F.friction_arm(DISK), 2 * 0.06 / 3, rtol=1e-6)
  # The closed form with a CoM offset against a fine numerical integral.
  off = jp.box(1.0, (0.3, 0.1, 0.1), support="uniform", com_offset=(0.05, 0.02))
  xs = (np.arange(600) + 0.5) / 600 * 0.3 - 0.15 - 0.05
  ys = (np.arange(200) + 0.5) / 200 * 0.1 - 0.05 - 0.02
  numeric = np.mean(np.hypot(*np.meshgrid(xs, ys)))
  np.testing.assert_allclose(F.friction_arm(off), numeric, rtol=1e-4)


@pytest.mark.parametrize("obj", [BOX, UNIFORM_BOX, DISK, jp.TABLE_I["prism"]],
                         ids=["corners", "uniform", "disk", "prism"])
@pytest.mark.parametrize("model", ["energy", "coupled"])
def test_pure_slide_travels_v2_over_2g_mu(obj, model):
  twist = jnp.array([0.8, -0.6, 0.0])  # |v| = 1
  rest = jp.slide(obj, twist, model)
  expected = np.array([0.8, -0.6]) / (2 * G * float(obj.mu_d))
  np.testing.assert_allclose(rest[:2], expected, rtol=_CLOSED_FORM_RTOL, atol=1e-6)
  assert abs(float(rest[2])) < 1e-5


@pytest.mark.parametrize("obj", [BOX, UNIFORM_BOX, DISK], ids=["corners", "uniform", "disk"])
def test_pure_spin_turns_i_w2_over_2cf(obj):
  omega = 5.0
  exact = float(obj.inertia) * omega**2 / (2 * float(F.spin_torque(obj)))
  np.testing.assert_allclose(jp.slide(obj, jnp.array([0, 0, omega]), "energy")[2], exact,
                             rtol=1e-6)
  coupled = jp.slide(obj, jnp.array([0, 0, omega]), "coupled")
  # The coupled model sums the points; closed forms hold for the continuum.
  rtol = _CLOSED_FORM_RTOL if obj.support == "corners" else _GRID_RTOL
  np.testing.assert_allclose(coupled[2], exact, rtol=rtol)
  assert np.linalg.norm(coupled[:2]) < 1e-6


def test_farkas_disk_ratio_and_joint_stop():
  disk = fine_disk()
  radius = 0.06
  for eps0 in (0.2, 3.0):  # from both sides of the fixed point
    omega0 = 5.0
    t, _, vel = F.slide_trajectory(disk, jnp.array([eps0 * radius * omega0, 0.0, omega0]))
    speed, spin = np.hypot(vel[:, 0], vel[:, 1]), np.abs(vel[:, 2])
    ratio = speed / (radius * spin)
    # The ratio is drawn to eps* as the motion dies out (slowly, so read it
    # once the speed is down by e^-12).
    np.testing.assert_allclose(ratio[-3:], _FARKAS_EPS, atol=_FARKAS_TOL)
    # Both die out together: neither stops while the other still moves.
    late = speed < 1e-3 * speed[0]
    assert np.all(spin[late] > 0) and np.all(speed[late] > 0)
    assert np.all(np.abs(np.log(ratio[late] / _FARKAS_EPS)) < 0.1)
    assert np.all(np.diff(np.asarray(t)) >= 0)


def test_farkas_closed_form_rates_at_start():
  # Elliptic-integral forms of the physics notes at eps = 0.5 (k = eps).
  from scipy.special import ellipe, ellipk
  eps = 0.5
  m_param = eps**2  # scipy takes m = k^2
  K, E = ellipk(m_param), ellipe(m_param)
  f_exact = 4 / (3 * np.pi * eps) * ((1 + eps**2) * E - (1 - eps**2) * K)
  t_exact = 4 / (9 * np.pi) * ((4 - 2 * eps**2) * E - (1 - eps**2) * K)
  disk = fine_disk()
  radius, omega = 0.06, 4.0
  state = jnp.array([[0.0], [0.0], [0.0], [eps * radius * omega], [0.0], [omega]])
  rates, _ = F._support_forces(disk, state)
  mu_g = float(disk.mu_d) * G
  np.testing.assert_allclose(-rates[3, 0] / mu_g, f_exact, rtol=5e-3)
  inertia_ratio = radius**2 / 2  # I / m
  np.testing.assert_allclose(-rates[5, 0] * inertia_ratio / (mu_g * radius), t_exact, rtol=5e-3)


def test_combined_case_of_the_physics_notes():
  # v = (1, 0) m/s, w = 3 rad/s on Box 1. Physics notes: MuJoCo 0.176 m and
  # 0.381 rad; coupled corners without load transfer 0.176 m, 0.366 rad.
  twist = jnp.array([1.0, 0.0, 3.0])
  flat = jp.slide(BOX.replace(load_transfer=jnp.float32(0.0)), twist, "coupled")
  np.testing.assert_allclose(np.linalg.norm(flat[:2]), 0.176, atol=1e-3)
  np.testing.assert_allclose(flat[2], 0.366, atol=2e-3)
  # Load transfer moves the turn towards MuJoCo's.
  rest = jp.slide(BOX, twist, "coupled")
  np.testing.assert_allclose(np.linalg.norm(rest[:2]), 0.176, atol=1e-3)
  assert abs(float(rest[2]) - 0.381) < abs(float(flat[2]) - 0.381)


def test_integrator_converged():
  twists = jax.random.uniform(jax.random.PRNGKey(3), (64, 3), minval=-1, maxval=1) * jnp.array(
      [1.4, 1.4, 6.0])
  default = jp.slide(BOX, twists, "coupled")
  fine = F.slide_coupled(BOX, twists, step=0.05, span=16.0)
  err = np.abs(np.asarray(default - fine))
  # Typical cases are converged to 0.1 mm; fast spins near a sticking corner
  # keep up to a few mrad of step error, under MuJoCo's own noise (0.004 rad).
  assert np.percentile(err[:, :2], 95) < 2e-4 and err[:, :2].max() < 1.5e-3  # [m]
  assert np.percentile(err[:, 2], 95) < 1e-3 and err[:, 2].max() < 5e-3  # [rad]


# --- fast model ------------------------------------------------------------


def slide_scale_errors(obj, twists, rest, ref):
  """|translation| and |rotation| errors as shares of the slide scale rho^2 / (2 g mu_d)."""
  k = float(F.gyration_radius(obj))
  twists = np.asarray(twists)
  scale = (np.sum(twists[:, :2]**2, 1) + k**2 * twists[:, 2]**2) / (2 * G * float(obj.mu_d))
  return (np.linalg.norm(np.asarray(rest)[:, :2] - np.asarray(ref)[:, :2], axis=1) / scale,
          np.abs(np.asarray(rest)[:, 2] - np.asarray(ref)[:, 2]) / (scale / k))


@pytest.mark.parametrize("name", ["box1", "cylinder"])
def test_fast_model_agrees_with_integrator(name):
  obj = jp.TABLE_I[name]
  table = jp.slide_table_for(obj)
  twists = jax.random.uniform(jax.random.PRNGKey(1), (500, 3), minval=-1, maxval=1) * jnp.array(
      [1.4, 1.4, 6.0])
  ref = np.asarray(jp.slide(obj, twists, "coupled"))
  fast = np.asarray(jp.slide(obj, twists, table))
  err_t, err_r = slide_scale_errors(obj, twists, fast, ref)
  assert np.percentile(err_t, 95) < _FAST_TOL and np.percentile(err_r, 95) < _FAST_TOL
  # Against each case's own travel and turn, the median is within 1% too.
  own_t = np.linalg.norm(fast[:, :2] - ref[:, :2], axis=1) / np.linalg.norm(ref[:, :2], axis=1)
  own_r = np.abs(fast[:, 2] - ref[:, 2]) / np.maximum(np.abs(ref[:, 2]), 1e-3)
  assert np.median(own_t) < _FAST_TOL and np.median(own_r) < _FAST_TOL


@pytest.mark.parametrize("name", ["box1", "cylinder"])
def test_fast_model_at_every_slide_length(name):
  # Short slides (sigma < 0.2, the scaling law's end), long ones (sigma up to
  # 100, the body turns many times) and twists near the poles (almost pure
  # spins) and the equator (almost pure slides) of the direction sphere.
  obj = jp.TABLE_I[name]
  table = jp.slide_table_for(obj)
  twists = jax.random.uniform(jax.random.PRNGKey(1), (500, 3), minval=-1, maxval=1) * jnp.array(
      [1.4, 1.4, 6.0])
  for gain in ([0.1, 0.1, 0.1], [2.5, 2.5, 2.5], [0.03, 0.03, 1.0], [1.0, 1.0, 0.03]):
    t = twists * jnp.array(gain)
    err_t, err_r = slide_scale_errors(obj, t, jp.slide(obj, t, table), jp.slide(obj, t, "coupled"))
    assert np.percentile(err_t, 95) < _CELLS_TOL and np.percentile(err_r, 95) < _CELLS_TOL, gain


@pytest.mark.parametrize("name", ["box1", "cylinder"])
def test_fast_model_pure_spins_and_slides(name):
  # A pure spin lies on a pole (it once read latitude atan(k omega) there and
  # turned Box 1 0.10 rad for 0.22); p = +-pi is the table's seam.
  obj = jp.TABLE_I[name]
  omega = jnp.array([-6.0, -2.0, 0.3, 3.0, 6.0])
  angle = jnp.linspace(-jnp.pi, jnp.pi, 9)
  speed = jnp.linspace(0.1, 1.4, 9)
  spins = jnp.stack([0 * omega, 0 * omega, omega], -1)
  slides = jnp.stack([speed * jnp.cos(angle), speed * jnp.sin(angle), 0 * angle], -1)
  twists = jnp.concatenate([spins, slides])
  err_t, err_r = slide_scale_errors(obj, twists, jp.slide(obj, twists, jp.slide_table_for(obj)),
                                    jp.slide(obj, twists, "coupled"))
  assert err_t.max() < _CELLS_TOL and err_r.max() < _CELLS_TOL


def test_float16_cells_cost_no_accuracy():
  table = jp.slide_table_for(BOX)
  assert table.cells.dtype == jnp.float16 and table.cells.shape[-1] == 24  # 48 bytes a lookup
  refine = table.cells.shape[0] // (table.values.shape[0] - 1)
  wide = dataclasses.replace(table, cells=F._corner_cells(F._refine(table.values, refine)))
  twists = jax.random.uniform(jax.random.PRNGKey(2), (2000, 3), minval=-1, maxval=1) * jnp.array(
      [1.4, 1.4, 6.0])
  err_t, err_r = slide_scale_errors(BOX, twists, jp.slide(BOX, twists, table),
                                    jp.slide(BOX, twists, wide))
  assert err_t.max() < _HALF_TOL and err_r.max() < _HALF_TOL


def test_fast_model_follows_mu_without_a_new_table():
  # Exact for every mu_d without load transfer; with it, the transfer's gain
  # stays at the table's mu_d, a few percent of the turn at half or twice it.
  flat = BOX.replace(load_transfer=jnp.float32(0.0))
  flat_table = F.build_slide_table(flat)
  twist = jnp.array([0.7, 0.2, 2.0])
  for mu in (0.15, 0.6):
    for obj, table, atol in ((flat, flat_table, 2e-3), (BOX, jp.slide_table_for(BOX), 1e-2)):
      obj = obj.replace(mu_d=jnp.float32(mu))
      np.testing.assert_allclose(jp.slide(obj, twist, table), jp.slide(obj, twist, "coupled"),
                                 atol=atol)


# --- properties ------------------------------------------------------------

finite = st.floats(-50, 50, allow_nan=False, width=32)


@settings(max_examples=40, deadline=None)
@given(st.lists(finite, min_size=3, max_size=3))
def test_no_nan_for_any_finite_twist(twist):
  twist = jnp.array(twist, jnp.float32)
  for model in ("energy", "coupled", jp.slide_table_for(BOX)):
    assert np.all(np.isfinite(np.asarray(jp.slide(BOX, twist, model))))


@settings(max_examples=15, deadline=None)
@given(st.floats(-2, 2), st.floats(-2, 2), st.floats(-8, 8))
def test_energy_never_increases(vx, vy, omega):
  if abs(vx) + abs(vy) + abs(omega) < 1e-3:
    return
  _, _, vel = F.slide_trajectory(BOX, jnp.array([vx, vy, omega]))
  vel = np.asarray(vel, dtype=np.float64)
  k2 = float(BOX.inertia / BOX.mass)
  energy = vel[:, 0]**2 + vel[:, 1]**2 + k2 * vel[:, 2]**2
  assert np.all(np.diff(energy) <= 1e-6 * energy[0])


@settings(max_examples=15, deadline=None)
@given(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-6, 6))
def test_mirror_and_half_turn_symmetry_of_a_box(vx, vy, omega):
  twist = jnp.array([vx, vy, omega])
  for model in ("energy", "coupled"):
    rest = np.asarray(jp.slide(BOX, twist, model))
    # Mirror y -> -y flips vy and omega.
    mirrored = np.asarray(jp.slide(BOX, jnp.array([vx, -vy, -omega]), model))
    np.testing.assert_allclose(mirrored, rest * [1, -1, -1], atol=1e-4)
    # A half turn maps the box onto itself: (vx, vy) -> -(vx, vy).
    turned = np.asarray(jp.slide(BOX, jnp.array([-vx, -vy, omega]), model))
    np.testing.assert_allclose(turned, rest * [-1, -1, 1], atol=1e-4)


@settings(max_examples=15, deadline=None)
@given(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-6, 6), st.floats(0, 6.2))
def test_rotation_symmetry_of_a_disk(vx, vy, omega, phi):
  disk = jp.TABLE_I["cylinder"]  # 16 rim points: symmetric under any turn up to the points
  c, s = np.cos(phi), np.sin(phi)
  rest = np.asarray(jp.slide(disk, jnp.array([vx, vy, omega]), "energy"))
  turned = np.asarray(jp.slide(disk, jnp.array([c * vx - s * vy, s * vx + c * vy, omega]),
                               "energy"))
  np.testing.assert_allclose(turned[:2], [c * rest[0] - s * rest[1], s * rest[0] + c * rest[1]],
                             atol=1e-5)


@settings(max_examples=15, deadline=None)
# Both twist and s * twist stay within the validated pokes (|v| <= 1.5 m/s,
# |omega| <= 6 rad/s); far beyond (9 rad turns, 3 m slides) the step error grows.
@given(st.floats(-0.75, 0.75), st.floats(-0.75, 0.75), st.floats(-3, 3), st.floats(0.5, 2))
# A spin-led slide that a fresh clone's random examples found (0.5% in the turn).
@example(vx=0.0, vy=0.125, omega=3.0, s=2.0)
def test_s2_scaling_law(vx, vy, omega, s):
  twist = jnp.array([vx, vy, omega])
  # Exact for the energy model; for the coupled model exact where the support
  # is axisymmetric (rim), since only the turning body frame breaks it.
  for obj, model in ((BOX, "energy"), (jp.TABLE_I["cylinder"], "coupled")):
    base = np.asarray(jp.slide(obj, twist, model))
    scaled = np.asarray(jp.slide(obj, s * twist, model))
    # 16 rim points are axisymmetric only up to ~1e-3 of how far they move: the
    # slide plus the spin's arc (a spin-led slide broke 5e-4 of the slide alone
    # by 2% of its small sideways drift, unchanged with a 10x finer step).
    arm = float(np.max(np.linalg.norm(np.asarray(obj.support_points), axis=1)))
    motion = np.linalg.norm(base[:2]) + (arm * abs(base[2]) if model == "coupled" else 0.0)
    share = 4e-3 if model == "coupled" else 5e-4  # the energy model is exact
    # The rim's turn too: a spin-led slide (0.125 m/s, 3 rad/s, s = 2) turned
    # 0.2796 rad against 4 x 0.0695 (0.5%) and drifted sideways 0.11 mm more
    # (3.6e-3 of its motion), its points meeting the slide at other angles as
    # the body turns 4 times as far.
    rtol = 1e-2 if model == "coupled" else 2e-3
    np.testing.assert_allclose(scaled, s**2 * base, rtol=rtol, atol=1e-5 + share * s**2 * motion)
  # Pure slides and pure spins of the box obey it exactly too.
  for t in (jnp.array([vx, vy, 0.0]), jnp.array([0.0, 0.0, omega])):
    np.testing.assert_allclose(jp.slide(BOX, s * t, "coupled"), s**2 * jp.slide(BOX, t, "coupled"),
                               rtol=2e-3, atol=1e-5)


# --- gradients -------------------------------------------------------------


@pytest.mark.parametrize("twist", [[0.0, 0.0, 0.0], [0.0, 0.0, 4.0], [0.9, -0.3, 0.0]],
                         ids=["zero", "pure_spin", "pure_slide"])
@pytest.mark.parametrize("model", ["energy", "coupled", "fast"])
def test_grad_finite_at_special_twists(twist, model):
  m = jp.slide_table_for(BOX) if model == "fast" else model
  jac = jax.jacobian(lambda t: jp.slide(BOX, t, m))(jnp.array(twist))
  assert np.all(np.isfinite(np.asarray(jac)))
  obj_grad = jax.grad(lambda o: jnp.sum(jp.slide(o, jnp.array(twist), m)))(BOX)
  assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(obj_grad))


def test_grad_matches_finite_differences():
  with jax.enable_x64(True):
    obj = jp.box(0.21, (0.237, 0.199, 0.102), mu_d=0.3)
    twist = jnp.array([0.8, 0.3, 2.5], jnp.float64)
    for model in ("energy", "coupled"):
      jac = np.asarray(jax.jacobian(lambda t: jp.slide(obj, t, model))(twist))
      h = 1e-6
      fd = np.stack([(np.asarray(jp.slide(obj, twist + h * e, model)) -
                      np.asarray(jp.slide(obj, twist - h * e, model))) / (2 * h)
                     for e in np.eye(3)], -1)
      np.testing.assert_allclose(jac, fd, rtol=_FD_RTOL, atol=1e-7)
    # With respect to object parameters, through the coupled integrator.
    def rest_of(mu, inertia, spread):
      o = obj.replace(mu_d=mu, inertia=inertia, support_points=spread * obj.support_points)
      return jp.slide(o, twist, "coupled")
    args = (jnp.float64(0.3), obj.inertia, jnp.float64(1.0))
    for i in range(3):
      grad = np.asarray(jax.jacobian(rest_of, argnums=i)(*args))
      h = 1e-6 * float(args[i])
      plus = list(args)
      minus = list(args)
      plus[i] = args[i] + h
      minus[i] = args[i] - h
      fd = (np.asarray(rest_of(*plus)) - np.asarray(rest_of(*minus))) / (2 * h)
      np.testing.assert_allclose(grad, fd, rtol=_FD_RTOL, atol=1e-7)


def test_float64_under_x64():
  with jax.enable_x64(True):
    obj = jp.box(0.21, (0.237, 0.199, 0.102))
    assert jp.slide(obj, jnp.array([1.0, 0.0, 2.0]), "coupled").dtype == jnp.float64
  assert jp.slide(BOX, jnp.array([1.0, 0.0, 2.0]), "coupled").dtype == jnp.float32


def test_no_recompilation_on_repeated_calls():
  traces = []

  @jax.jit
  def run(obj, twist):
    traces.append(1)
    return jp.slide(obj, twist, "coupled")

  for i in range(3):
    run(BOX.replace(mu_d=jnp.float32(0.2 + 0.1 * i)), jnp.full((8, 3), 0.5 + i, jnp.float32))
  assert len(traces) == 1


def test_bad_model_and_shape_are_refused():
  with pytest.raises(ValueError, match="model must be"):
    jp.slide(BOX, jnp.zeros(3), "newton")
  with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
    jp.slide(BOX, jnp.zeros(2), "energy")


def test_nan_input_is_refused_eagerly_and_passes_under_jit():
  with pytest.raises(ValueError, match="twist must be finite"):
    jp.slide(BOX, jnp.array([1.0, jnp.nan, 0.0]), "coupled")
  with pytest.raises(ValueError, match="impulse must be finite"):
    jp.poke(BOX, jnp.zeros(3), jnp.array([0.1185, 0.0]), jnp.array([jnp.inf, 0.0]))
  with pytest.raises(ValueError, match="pose0 must be finite"):
    jp.rollout(BOX, jnp.array([0.0, jnp.nan, 0.0]), jnp.zeros((2, 2)), jnp.zeros((2, 2)))
  # Under jit nothing can be inspected: the value flows through (NaN in, NaN out).
  out = jax.jit(lambda t: jp.slide(BOX, t, "energy"))(jnp.array([1.0, jnp.nan, 0.0]))
  assert np.isnan(np.asarray(out)).any()


@pytest.mark.parametrize("model", ["energy", "coupled", "fast"])
@pytest.mark.parametrize("field, value", [("mu_d", float("nan")), ("mass", -0.2)])
def test_slide_refuses_a_nan_or_negative_parameter(model, field, value):
  bad = BOX.replace(**{field: jnp.float32(value)})
  with pytest.raises(ValueError, match=f"{field} must be a finite positive scalar"):
    jp.slide(bad, jnp.array([1.0, 0.0, 3.0]), model)
