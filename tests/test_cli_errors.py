"""The `jaxpoke` command as a script sees it: exit codes, one-line errors, JSON status.

Each case runs the installed entry point's code in a subprocess (`python -m
jaxpoke.cli`), so what is checked is what a shell gets: the exit status,
stdout, stderr, and no traceback.
"""

import glob
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

import jaxpoke
from jaxpoke import cli_status

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LOG = os.path.join(ROOT, "examples", "box1_demo", "poke_log.csv")


@pytest.fixture(scope="module")
def env(tmp_path_factory):
  # One cache for the module's runs, none of it in the user's home.
  cache = tmp_path_factory.mktemp("cache")
  return dict(os.environ, JAX_PLATFORMS="cpu", JAXPOKE_CACHE_DIR=str(cache))


def jaxpoke_cli(env, *argv, timeout=300, **changes):
  run_env = {k: v for k, v in dict(env, **changes).items() if v is not None}
  return subprocess.run([sys.executable, "-m", "jaxpoke.cli", *argv], env=run_env, cwd=ROOT,
                        capture_output=True, text=True, timeout=timeout)


def refused(proc, *words, code=cli_status.BAD_INPUT):
  """The run ended with `code`, one error line naming every word, and no traceback."""
  assert proc.returncode == code, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
  assert "Traceback" not in proc.stderr, proc.stderr
  errors = [line for line in proc.stderr.splitlines() if ": error: " in line]
  assert len(errors) == 1, proc.stderr
  for word in words:
    assert word in errors[0], (word, errors[0])
  return errors[0]


def unwritable_folder(tmp_path):
  """A folder no file can be created in, for whoever runs the tests."""
  if os.geteuid() == 0:
    return "/proc"  # root writes through permission bits, not into procfs
  folder = tmp_path / "read_only"
  folder.mkdir()
  folder.chmod(0o555)
  return str(folder)


def test_version_and_bare_command(env):
  proc = jaxpoke_cli(env, "--version")
  assert proc.returncode == 0 and proc.stdout.strip() == f"jaxpoke {jaxpoke.__version__}"
  bare = jaxpoke_cli(env)
  assert bare.returncode == cli_status.BAD_INPUT and "exit status" in bare.stderr
  assert "slide" in bare.stderr and not bare.stdout


def test_help_documents_the_exit_codes(env):
  proc = jaxpoke_cli(env, "identify", "--help")
  assert proc.returncode == 0
  text = " ".join(proc.stdout.split())
  assert "3 it ran but the result is not what was asked" in text and "2 bad input" in text
  assert "--quiet" in text and "--verbose" in text


def test_negative_vector_values(env):
  proc = jaxpoke_cli(env, "slide", "--model", "energy", "--twist", "-1,0,0", "--json")
  assert proc.returncode == 0, proc.stderr
  result = json.loads(proc.stdout)
  assert result["status"] == "ok" and result["rest_pose"]["dx"] < 0


def test_non_finite_result_is_not_success(env):
  proc = jaxpoke_cli(env, "slide", "--twist", "1e30,0,3", "--json")
  assert proc.returncode == cli_status.NOT_ACHIEVED, proc.stderr
  assert json.loads(proc.stdout)["status"] == "non_finite"


def test_unreachable_goal_is_not_success(env):
  proc = jaxpoke_cli(env, "plan", "--goal", "3,3,0", "--max-pokes", "1", "--method", "random",
                     "--model", "energy", "--json")
  assert proc.returncode == cli_status.NOT_ACHIEVED, proc.stderr[-2000:]
  result = json.loads(proc.stdout)
  assert result["status"] == "unreachable" and not result["reachable"]


def test_unconverged_fit_is_not_success(env):
  # The demo's box log, read as a cylinder's: the fit is not a result.
  proc = jaxpoke_cli(env, "identify", LOG, "--object", "cylinder", "--json")
  assert proc.returncode == cli_status.NOT_ACHIEVED, proc.stderr[-2000:]
  result = json.loads(proc.stdout)
  assert result["status"] == "not_converged" and not result["valid"] and result["reason"]


def test_a_log_of_unknown_objects_needs_a_model(env, tmp_path):
  # A log naming no preset: refused with its ids, never fitted as a default box.
  from jaxpoke.logs import save_log
  from jaxpoke.synthetic import synthetic_log

  path = tmp_path / "crate.csv"
  save_log(synthetic_log(jaxpoke.TABLE_I["box1"], 3, 0, object_ids=["crate7"]), path)
  proc = jaxpoke_cli(env, "identify", str(path), "--json")
  refused(proc, "'crate7'", "not a preset", "--object", "--objects TABLE.json")
  assert json.loads(proc.stdout)["status"] == "bad_input"


@pytest.mark.parametrize("argv, words", [
    (("slide", "--twist", "1,0"), ("--twist", "3 comma-separated")),
    (("slide", "--twist", "nan,0,0"), ("--twist", "finite")),
    (("slide", "--object", "box9", "--twist", "1,0,0"), ("box9", "neither a preset")),
    (("identify", LOG, "--noise", "0,0"), ("--noise", "> 0")),
    (("identify", "/no/such/log.csv"), ("/no/such/log.csv", "no such file")),
])
def test_bad_input_exits_2_with_one_line(env, argv, words):
  refused(jaxpoke_cli(env, *argv), *words)


@pytest.mark.parametrize("argv", [("demo", "--pokes", "0"), ("plan", "--goal", "1,0,0",
                                                             "--max-pokes", "0")])
def test_poke_counts_have_the_same_bounds(env, argv):
  proc = jaxpoke_cli(env, *argv)
  assert proc.returncode == cli_status.BAD_INPUT
  assert "must be a whole number of pokes >= 1, got '0'" in proc.stderr


def test_bad_input_with_json_prints_a_status(env):
  proc = jaxpoke_cli(env, "slide", "--twist", "1,0", "--json")
  refused(proc, "--twist")
  result = json.loads(proc.stdout)
  assert result == dict(status="bad_input", exit_code=2, message=result["message"])


def test_directories_where_files_belong(env, tmp_path):
  folder = str(tmp_path)
  refused(jaxpoke_cli(env, "slide", "--twist", "1,0,0", "--object", folder), folder,
          "is a directory")
  refused(jaxpoke_cli(env, "identify", folder), folder, "is a directory")
  refused(jaxpoke_cli(env, "sweep", folder), folder, "is a directory")
  refused(jaxpoke_cli(env, "plan", "--goal", "0.6,0.1,0.8", "--plot", folder), folder,
          "is a directory")


def test_wrong_file_kinds(env, tmp_path):
  array = tmp_path / "box.json"
  array.write_text("[0.2, 0.1]")
  refused(jaxpoke_cli(env, "slide", "--twist", "1,0,0", "--object", str(array)), str(array),
          "JSON list", "one JSON object")
  noise = tmp_path / "log.npz"
  noise.write_bytes(os.urandom(4096))
  refused(jaxpoke_cli(env, "identify", str(noise)), str(noise), "not an .npz archive")


def test_unwritable_outputs_are_refused_before_the_work(env, tmp_path):
  folder = unwritable_folder(tmp_path)
  began = time.perf_counter()
  refused(jaxpoke_cli(env, "plan", "--goal", "0.6,0.1,0.8", "--plot",
                      os.path.join(folder, "plan.png")), "--plot", folder)
  refused(jaxpoke_cli(env, "identify", LOG, "--plot", os.path.join(folder, "res.png")),
          "--plot", folder)
  refused(jaxpoke_cli(env, "demo", "--out", os.path.join(folder, "demo")), "--out", folder)
  # Refused up front: no planning, fitting or episode ran (each takes 10 s or more).
  assert time.perf_counter() - began < 60


def test_video_without_gl_is_refused_before_the_episode(env, tmp_path):
  proc = jaxpoke_cli(env, "demo", "--video", "--out", str(tmp_path / "demo"),
                     MUJOCO_GL="glfw", DISPLAY=None, WAYLAND_DISPLAY=None, timeout=120)
  refused(proc, "--video", "OpenGL")


def test_quiet_and_verbose(env):
  quiet = jaxpoke_cli(env, "slide", "--model", "energy", "--twist", "1,0,0", "--quiet")
  assert quiet.returncode == 0 and quiet.stderr == "" and "rest pose" in quiet.stdout
  verbose = jaxpoke_cli(env, "slide", "--model", "energy", "--twist", "1,0,0", "-v")
  assert verbose.returncode == 0 and "JAX compilation cache" in verbose.stderr


_SWEEP = """
task = "slide"
model = "coupled"
chunk_size = 200
[object]
preset = "box1"
[design.axes]
mu_d = {start = 0.2, stop = 0.5, num = 20}
vx = {start = 0.1, stop = 1.0, num = 20}
omega = {start = -3, stop = 3, num = 4000}
"""
# ~1 min of chunks on 2 cores: the interrupt lands long before the end.
_SWEEP_CHUNKS = 8000


def test_ctrl_c_in_a_sweep_says_how_to_resume(env, tmp_path):
  config = tmp_path / "sweep.toml"
  config.write_text(textwrap.dedent(_SWEEP))
  out = str(tmp_path / "out")
  # A pytest-xdist worker ignores SIGINT, and a child that starts with SIGINT
  # ignored never gets Python's KeyboardInterrupt handler: give it the
  # default disposition a terminal's Ctrl-C meets.
  proc = subprocess.Popen([sys.executable, "-m", "jaxpoke.cli", "sweep", str(config), "--out",
                           out], env=env, cwd=ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True,
                          preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
  deadline = time.time() + 120
  while len(glob.glob(os.path.join(out, "data", "chunk-*.parquet"))) < 2:
    assert proc.poll() is None, proc.stderr.read()[-2000:]
    assert time.time() < deadline, "no chunk written in time"
    time.sleep(0.02)
  proc.send_signal(signal.SIGINT)
  stdout, stderr = proc.communicate(timeout=60)
  on_disk = len(glob.glob(os.path.join(out, "data", "chunk-*.parquet")))
  assert on_disk < _SWEEP_CHUNKS, "the sweep ended before the interrupt"
  assert proc.returncode == cli_status.INTERRUPTED, stderr[-2000:]
  assert "Traceback" not in stderr
  line = next(line for line in stderr.splitlines() if "interrupted" in line)
  assert f"{on_disk} of {_SWEEP_CHUNKS} on disk" in line and "again to resume" in line
  assert not [n for n in os.listdir(os.path.join(out, "data")) if "tmp" in n]
  # Resuming skips what is on disk and goes on from there (a few chunks of it).
  resumed = jaxpoke_cli(env, "sweep", str(config), "--out", out, "--no-progress",
                        "--max-chunks", "3")
  assert resumed.returncode == 0, resumed.stderr[-2000:]
  assert "wrote 3 chunk(s)" in resumed.stdout and f"{on_disk} already on disk" in resumed.stdout
  assert f"{_SWEEP_CHUNKS - on_disk - 3} chunk(s) to go" in resumed.stdout
  assert len(glob.glob(os.path.join(out, "data", "chunk-*.parquet"))) == on_disk + 3


def test_caches_share_one_root_and_respect_the_users_jax_cache(env, tmp_path):
  show = ("from jaxpoke.cache import enable_compilation_cache as e; "
          "from jaxpoke.robot.workspace_map import radial_cache_dir as r; "
          "print(e()); print(r().parent / 'jax')")
  ours = subprocess.run([sys.executable, "-c", show], capture_output=True, text=True,
                        env=dict(env, JAXPOKE_CACHE_DIR=str(tmp_path / "root")))
  # The IK seed tables and JAX's programs under the same root.
  assert ours.stdout.split() == [str(tmp_path / "root" / "jax")] * 2
  theirs = subprocess.run([sys.executable, "-c", show], capture_output=True, text=True,
                          env=dict(env, JAX_COMPILATION_CACHE_DIR=str(tmp_path / "mine")))
  assert theirs.stdout.split()[0] == str(tmp_path / "mine")
  home = subprocess.run([sys.executable, "-c", show], capture_output=True, text=True,
                        env={**{k: v for k, v in env.items()
                                if k not in ("JAXPOKE_CACHE_DIR", "XDG_CACHE_HOME")},
                             "HOME": str(tmp_path / "home")})
  assert home.stdout.split() == [str(tmp_path / "home" / ".cache" / "jaxpoke" / "jax")] * 2


def test_cache_reports_and_clears_only_its_own_folders(env, tmp_path):
  root = tmp_path / "root"
  (root / "programs").mkdir(parents=True)
  (root / "programs" / "plan-x.xla").write_bytes(b"x" * 1000)
  (root / "slide_tables").mkdir()
  (root / "slide_tables" / "t.npz").write_bytes(b"y" * 500)
  (root / "mine").mkdir()
  (root / "mine" / "keep.txt").write_text("the user's own")
  run = jaxpoke_cli(env, "cache", "--json", JAXPOKE_CACHE_DIR=str(root))
  assert run.returncode == cli_status.OK, run.stderr
  out = json.loads(run.stdout)
  assert out["status"] == "ok" and out["root"] == str(root)
  assert out["folders"]["programs"] == {"files": 1, "bytes": 1000}
  assert out["folders"]["slide_tables"] == {"files": 1, "bytes": 500}
  run = jaxpoke_cli(env, "cache", "--clear", "--json", JAXPOKE_CACHE_DIR=str(root))
  assert json.loads(run.stdout)["freed_bytes"] == 1500
  assert not (root / "programs").exists() and not (root / "slide_tables").exists()
  assert (root / "mine" / "keep.txt").read_text() == "the user's own"
  # A root that is a file is refused, not reported empty.
  refused(jaxpoke_cli(env, "cache", JAXPOKE_CACHE_DIR=str(root / "mine" / "keep.txt")),
          "is a file, not a folder", "JAXPOKE_CACHE_DIR")


def test_a_reader_that_closes_stdout_early_gets_no_traceback(env):
  # `jaxpoke ... | true`: the reader is gone before the JSON is written; with
  # stdout buffered (no PYTHONUNBUFFERED) the write fails only when flushed.
  env = {k: v for k, v in env.items() if k != "PYTHONUNBUFFERED"}
  proc = subprocess.Popen([sys.executable, "-m", "jaxpoke.cli", "cache", "--json"], env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE)
  proc.stdout.close()
  _, stderr = proc.communicate(timeout=300)
  assert proc.returncode == cli_status.STDOUT_CLOSED
  assert b"Traceback" not in stderr
