"""The `jaxpoke` command: output against the library, clear errors."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpoke as jp
from jaxpoke import cli_demo, cli_status
from jaxpoke.cli import main
from jaxpoke.demo import DemoResult
from jaxpoke.contour import contour_point
from jaxpoke.impact import tool_velocity_for_impulse
from jaxpoke.logs import PokeLog, concatenate, save_log
from jaxpoke.synthetic import synthetic_log


def run(capsys, *argv):
  code = main(list(argv))
  return code, capsys.readouterr()


def test_help_lists_the_subcommands(capsys):
  # Bare `jaxpoke` is a usage error: the help goes to stderr.
  code, out = run(capsys)
  assert code == cli_status.BAD_INPUT
  for command in ("slide", "plan", "identify", "demo", "sweep"):
    assert command in out.err


@pytest.mark.parametrize("model", ["energy", "coupled"])
def test_slide_json_matches_the_library(capsys, model):
  code, out = run(capsys, "slide", "--object", "box2", "--twist", "1,0,3", "--model", model,
                  "--json")
  assert code == 0
  result = json.loads(out.out)
  expected = np.asarray(jp.slide(jp.TABLE_I["box2"], jnp.array([1.0, 0.0, 3.0]), model))
  got = [result["rest_pose"][k] for k in ("dx", "dy", "dtheta")]
  np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-7)


def test_slide_reads_an_object_file(capsys, tmp_path):
  spec = tmp_path / "heavy.json"
  spec.write_text(json.dumps(dict(shape="box", mass=2.0, size=[0.3, 0.2, 0.1], mu_d=0.5)))
  code, out = run(capsys, "slide", "--object", str(spec), "--twist", "1,0,0", "--json")
  assert code == 0
  np.testing.assert_allclose(json.loads(out.out)["rest_pose"]["dx"], 1 / (2 * jp.GRAVITY * 0.5),
                             rtol=1e-3)


@pytest.mark.parametrize("argv, message", [
    (("slide", "--twist", "1,0"), "3 comma-separated"),
    (("slide", "--twist", "1,a,0"), "3 comma-separated"),
    (("slide", "--twist", "nan,0,0"), "finite"),
    (("slide", "--object", "box9", "--twist", "1,0,0"), "neither a preset"),
    (("identify", "/no/such/log.csv"), "no such file"),
])
def test_bad_input_is_refused_with_a_reason(capsys, argv, message):
  code, out = run(capsys, *argv)
  assert code == cli_status.BAD_INPUT
  assert message in out.err and len(out.err.strip().splitlines()) == 1


def test_identify_recovers_mu_from_a_log(capsys, tmp_path):
  obj = jp.TABLE_I["box1"].replace(mu_d=jnp.float32(0.25))
  log = synthetic_log(obj, 10, jax.random.PRNGKey(1), corrupt_frac=0.0)
  path = tmp_path / "pokes.csv"
  save_log(log, path)
  png = tmp_path / "res.png"
  code, out = run(capsys, "identify", str(path), "--object", "box1", "--fit", "mu_d",
                  "--json", "--plot", str(png))
  assert code == 0
  result = json.loads(out.out)
  assert abs(result["mu_d"] - 0.25) < 0.01
  assert png.stat().st_size > 1000


def _two_object_log(tmp_path, extra=None):
  """A log of 'cup' (mu_d 0.3) and 'crate' (mu_d 0.45), both Box 1 shaped, 8 pokes each."""
  logs = [synthetic_log(jp.TABLE_I["box1"].replace(mu_d=jnp.float32(mu)), 8, seed, object_ids=[name],
                        corrupt_frac=0.0)
          for name, mu, seed in (("cup", 0.3, 2), ("crate", 0.45, 3))]
  path = tmp_path / "two.csv"
  save_log(concatenate(logs + ([extra] if extra is not None else []), meta={}), path)
  return path


def test_identify_fits_every_object_of_a_table(capsys, tmp_path):
  path = _two_object_log(tmp_path)
  models = tmp_path / "models"
  models.mkdir()
  (models / "crate.json").write_text(json.dumps(dict(shape="box", mass=0.21,
                                                     size=[0.237, 0.199, 0.102])))
  table = tmp_path / "table.json"
  table.write_text(json.dumps({"cup": "box1", "crate": "models/crate.json", "mug": "box2"}))
  code, out = run(capsys, "identify", str(path), "--objects", str(table), "--fit", "mu_d",
                  "--json")
  assert code == 0, out.err
  result = json.loads(out.out)
  assert result["status"] == "ok" and result["n_valid"] == result["n_objects"] == 2
  for name, mu in (("cup", 0.3), ("crate", 0.45)):
    fit = result["objects"][name]
    assert fit["status"] == "ok" and fit["valid"] and abs(fit["mu_d"] / mu - 1) < 0.05
  assert "mug" in out.err  # a table entry the log does not hold is noted, not fitted
  # The same table as CSV, human output: one line per object.
  csv_table = tmp_path / "table.csv"
  csv_table.write_text("object_id,object\ncup,box1\ncrate,models/crate.json\n")
  code, out = run(capsys, "identify", str(path), "--objects", str(csv_table), "--fit", "mu_d")
  assert code == 0, out.err
  lines = out.out.strip().splitlines()
  assert "2 objects, 2 valid" in lines[0]
  assert [line.split()[0] for line in lines[1:]] == ["cup", "crate"]
  assert all("mu_d 0." in line and line.endswith("valid") for line in lines[1:])


def test_identify_table_with_an_invalid_fit_exits_3(capsys, tmp_path):
  # 'stuck' never moved: no usable rows, so its fit is not a result.
  stuck = PokeLog.from_arrays(object_id=["stuck"] * 4, pose_before=np.zeros((4, 3)),
                              contact_point=np.tile([-0.1, 0.0], (4, 1)),
                              pose_after=np.zeros((4, 3)), impulse=np.tile([0.2, 0.0], (4, 1)),
                              timestamp=np.arange(4.0))
  path = _two_object_log(tmp_path, stuck)
  table = tmp_path / "table.json"
  table.write_text(json.dumps({"cup": "box1", "crate": "box1", "stuck": "box1"}))
  code, out = run(capsys, "identify", str(path), "--objects", str(table), "--fit", "mu_d",
                  "--json")
  assert code == cli_status.NOT_ACHIEVED
  result = json.loads(out.out)
  assert result["status"] == "not_converged" and result["n_valid"] == 2
  assert result["objects"]["stuck"]["status"] == "not_converged"
  assert "no usable rows" in result["objects"]["stuck"]["reason"]
  assert result["objects"]["cup"]["status"] == "ok"


@pytest.mark.parametrize("options, words", [
    ((), ("'cup', 'crate'", "not presets", "--objects TABLE.json", "--object")),
    (("--object", "box1"), ("holds 2 objects", "--objects")),
    (("--objects", "TABLE"), ("no model for", "'crate'", "Add them")),
])
def test_identify_refuses_objects_without_a_model(capsys, tmp_path, options, words):
  path = _two_object_log(tmp_path)
  table = tmp_path / "table.json"
  table.write_text(json.dumps({"cup": "box1"}))
  options = tuple(str(table) if o == "TABLE" else o for o in options)
  code, out = run(capsys, "identify", str(path), *options)
  assert code == cli_status.BAD_INPUT
  assert len(out.err.strip().splitlines()) == 1 and out.out == ""
  for word in words:
    assert word in out.err, out.err


@pytest.mark.parametrize("content, words", [
    ("[1, 2]", ("JSON list", "object_id -> model")),
    ('{"cup": "box9"}', ("'cup'", "neither a preset", "no such file")),
    ('{"cup": 3}', ("'cup'", "must be a preset name")),
    ('{"cup": {"shape": "blob"}}', ("'cup'", "needs 'shape'")),
])
def test_identify_refuses_a_bad_table(capsys, tmp_path, content, words):
  path = _two_object_log(tmp_path)
  table = tmp_path / "table.json"
  table.write_text(content)
  code, out = run(capsys, "identify", str(path), "--objects", str(table))
  assert code == cli_status.BAD_INPUT
  for word in words:
    assert word in out.err, out.err


def test_identify_takes_the_preset_the_log_names(capsys, tmp_path):
  log = synthetic_log(jp.TABLE_I["box2"].replace(mu_d=jnp.float32(0.3)), 8, 4,
                      object_ids=["box2"], corrupt_frac=0.0)
  path = tmp_path / "box2.csv"
  save_log(log, path)
  code, out = run(capsys, "identify", str(path), "--fit", "mu_d", "--json")
  assert code == 0, out.err
  result = json.loads(out.out)
  assert result["object"] == "box2" and result["object_model"] == "presets named by the log"
  assert abs(result["mu_d"] / 0.3 - 1) < 0.05
  assert "the preset 'box2' that the log's object_id names" in out.err


def test_plan_json_reaches_a_goal_and_plots(capsys, tmp_path):
  png = tmp_path / "plan.png"
  code, out = run(capsys, "plan", "--object", "box1", "--start", "0.45,-0.15,0", "--goal",
                  "0.6,0.1,0.8", "--json", "--plot", str(png))
  assert code == 0
  result = json.loads(out.out)
  assert result["status"] == "ok" and result["reachable"] and 1 <= result["k"] <= 4
  # The reported impulses, rolled out by the library, end at the goal.
  poses = jp.rollout(jp.TABLE_I["box1"], jnp.array(result["start"]),
                     jnp.array(result["points"]), jnp.array(result["impulses"]), "coupled")
  np.testing.assert_allclose(poses[-1, :2], [0.6, 0.1], atol=5e-3)
  assert png.stat().st_size > 1000


def test_plan_robot_keeps_every_poke_within_the_impulse_space(capsys):
  # MuJoCo and the controller load only for this test, not at collection.
  from jaxpoke.sim.episode import EpisodeConfig, planner_options

  code, out = run(capsys, "plan", "--object", "box1", "--start", "0.45,-0.1,0", "--goal",
                  "0.6,0.1,0.8", "--robot", "--json")
  assert code == 0, out.out[-2000:]
  result = json.loads(out.out)
  assert result["robot"] and result["reachable"], result["message"]
  # Reachable, and the constraints hold within round-off: never "violated by 0.00 mm".
  assert result["violation_m"] <= 1e-6 and "violated" not in result["message"]
  obj = jp.TABLE_I["box1"]
  space = planner_options(obj, EpisodeConfig())["impulse_space"]
  for i in range(result["k"]):
    pose = np.array(result["poses"][i])
    point = np.array(result["points"][i])
    impulse = np.array(result["impulses"][i])
    # The body-frame normal at the poke point: the nearest contour sample's.
    us = np.linspace(0, 1, 4000, endpoint=False)
    pts, normals = contour_point(obj, jnp.asarray(us), 0.01)
    n = np.asarray(normals)[np.argmin(np.linalg.norm(np.asarray(pts) - point, axis=1))]
    v = np.asarray(tool_velocity_for_impulse(obj, jnp.asarray(point), jnp.asarray(n),
                                             jnp.asarray(impulse), space.restitution,
                                             space.directional_mass))
    c, s = np.cos(pose[2]), np.sin(pose[2])
    rot = np.array([[c, -s], [s, c]])
    world_v = rot @ v
    limit = float(space.max_speed(jnp.asarray(pose[:2] + rot @ point),
                                  jnp.arctan2(world_v[1], world_v[0])))
    assert np.linalg.norm(v) <= limit * 1.001, (i, np.linalg.norm(v), limit)


def test_plan_refuses_nan_goal(capsys):
  code, out = run(capsys, "plan", "--goal", "0.6,nan,0")
  assert code == cli_status.BAD_INPUT and "--goal must be finite" in out.err


def _fake_demo(success: bool):
  def row(n, mu):
    return dict(poke=n, impulse=[0.03, 0.16], impulse_measured=[0.04, 0.17],
                predicted=[0.48, 0.02, 0.61], observed=[0.48, 0.02, 0.60],
                true=[0.48, 0.02, 0.60], to_goal_m=0.144, to_goal_rad=0.2, miss_m=0.001,
                miss_rad=0.01, rehearsals=8, rehearsal_gain=1.07, mu_d=mu, mu_d_se=0.01,
                mass=0.2, mass_se=0.004)

  def fake(**kwargs):
    return DemoResult(rows=[row(1, 0.33), row(2, 0.35)], final_error=(0.0009, 0.004),
                      success=success, wall_time=1.0, sim_time=20.0, plot_path="f.png",
                      log_path="l.csv", video=None, violations=dict(relaxed=3),
                      notes=["poke 2: a note"], perfect_knowledge=False,
                      world="mu_d 0.36 (belief 0.3, +20%)", mu_d_true=0.36, mu_d_prior=0.3,
                      mu_d_final=0.35, mass_true=0.189, mass_prior=0.21, mass_final=0.19,
                      tool_time_constant_final=0.0187, support_spread_final=0.62,
                      com_shift_final=(0.003, 0.004), com_shift_true=(0.0, 0.006))

  return fake


@pytest.mark.parametrize("success", [True, False])
def test_demo_table_and_exit_status(capsys, monkeypatch, tmp_path, success):
  monkeypatch.setattr(cli_demo, "run_demo", _fake_demo(success))
  code, out = run(capsys, "demo", "--out", str(tmp_path), "--quiet")
  assert code == (cli_status.OK if success else cli_status.NOT_ACHIEVED)
  lines = out.out.splitlines()
  head = next(i for i, line in enumerate(lines) if line.lstrip().startswith("poke"))
  # Pokes count from 1, as in the figure and the notes.
  assert [lines[head + k].split()[0] for k in (1, 2)] == ["1", "2"]
  for column in ("to goal", "miss", "mu_d", "mass"):
    assert column in lines[head]
  legend = "\n".join(lines[head + 3:])
  for explained in ("J:", "th [rad]", "to goal, miss:", "rehearsed:", "mu_d, mass:"):
    assert explained in legend
  # The identified values beside the world's and the prior's.
  assert "mu_d: identified 0.350 +- 0.010, the world's 0.360 (-2.8%), the belief's prior 0.300" \
    in out.out
  assert "mass: identified 0.190 +- 0.004 kg, the world's 0.189 kg (+0.5%)" in out.out
  assert "tool contact: identified time constant 18.7 ms" in out.out
  assert "support: identified spread 0.62" in out.out
  assert "CoM: identified 5.0 mm from the camera's point, the world's 6.0 mm" in out.out
  assert "relaxed its torque-rate or collision rows on 3 of 20000 ticks" in out.out
  assert ("NOT within" in out.out) != success


def test_demo_json_status(capsys, monkeypatch, tmp_path):
  monkeypatch.setattr(cli_demo, "run_demo", _fake_demo(False))
  code, out = run(capsys, "demo", "--out", str(tmp_path), "--json", "--quiet")
  result = json.loads(out.out)
  assert code == cli_status.NOT_ACHIEVED and result["status"] == "not_within_tolerance"
  assert [p["poke"] for p in result["pokes"]] == [1, 2] and result["mu_d_true"] == 0.36


def test_demo_perfect_knowledge_takes_no_world_scales(capsys, tmp_path):
  code, out = run(capsys, "demo", "--perfect-knowledge", "--world-mu-scale", "1.1", "--out",
                  str(tmp_path))
  assert code == cli_status.BAD_INPUT and "--perfect-knowledge" in out.err
