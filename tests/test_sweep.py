"""jaxpoke.sweep: configs, per-case objects, devices, resume, memory, hosts.

The multi-device parts run in subprocesses with JAX_NUM_CPU_DEVICES=4 (set
before JAX starts there), so this session keeps its single CPU device.
"""

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpoke as jp
from jaxpoke import sweep
from jaxpoke.cli_run import add_common
from jaxpoke.cli_status import InputError

# Rows on 2, 3, 4 devices: the same bits (the same SPMD step on every device).
# Rows on 1 device against N >= 2: XLA compiles a one-device program without
# the SPMD partitioner and the coupled integrator's rows move by a few ulps
# (measured: 5e-7 relative in translation, 1.5e-6 rad in rotation).
_SINGLE_DEVICE_RTOL, _SINGLE_DEVICE_ATOL = 1e-5, 1e-6  # [1], [m or rad]
# scaled_box against the host factory (float32 arithmetic in another order).
_BUILDER_RTOL = 1e-6

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _config(**changes):
  data = dict(task="slide", model="energy", chunk_size=100, object={"preset": "box1"},
              design=dict(kind="grid", axes=dict(mu_d={"start": 0.1, "stop": 0.6, "num": 5},
                                                 vx={"start": -1.0, "stop": 1.0, "num": 7},
                                                 omega=[0.0, 2.0, -4.0])))
  data.update(changes)
  return data


def _toml(data: dict) -> str:
  """A TOML text of a config dict: top-level tables as sections, deeper ones inline."""
  def value(v):
    if isinstance(v, dict):
      return "{" + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
      return "[" + ", ".join(value(x) for x in v) + "]"
    return json.dumps(v)
  lines = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
  for k, v in data.items():
    if isinstance(v, dict):
      lines += [f"[{k}]"] + [f"{kk} = {value(x)}" for kk, x in v.items()]
  return "\n".join(lines) + "\n"


def _python(code: str, devices: int = 1, timeout: float = 120, env=None, wait=True):
  full_env = dict(os.environ, JAX_NUM_CPU_DEVICES=str(devices), JAX_PLATFORMS="cpu",
                  **(env or {}))
  full_env.pop("XLA_FLAGS", None)
  args = [sys.executable, "-c", textwrap.dedent(code)]
  if not wait:
    return subprocess.Popen(args, env=full_env, cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
  proc = subprocess.run(args, env=full_env, cwd=ROOT, capture_output=True, text=True,
                        timeout=timeout)
  assert proc.returncode == 0, proc.stderr[-3000:]
  return proc.stdout


# --------------------------------------------------------------------------
# Config validation.

BAD_CONFIGS = [
    (dict(speed=1), r"unknown key\(s\) \['speed'\]"),
    (dict(task="push"), r"task: must be one of 'slide', 'poke', 'plan'"),
    (dict(model="exact"), r"model: must be one of"),
    (dict(chunk_size="big"), r"chunk_size: expected an integer"),
    (dict(chunk_size=0), r"chunk_size: must be >= 1"),
    (dict(chunk_size=True), r"chunk_size: expected an integer"),
    (dict(design=dict(kind="grid", axes=dict(mu_d=[]))), r"design.axes.mu_d: empty list"),
    (dict(design=dict(kind="grid", axes=dict(mu_d={"start": 0.3, "stop": 0.3, "num": 4}))),
     r"empty range"),
    (dict(design=dict(kind="random", count=10, axes=dict(mu_d={"low": 0.5, "high": 0.1}))),
     r"design.axes.mu_d: empty range: need low < high"),
    (dict(design=dict(kind="grid", axes=dict(mu_d=[0.2, float("nan")]))),
     r"design.axes.mu_d\[1\]: must be finite"),
    (dict(design=dict(kind="grid", axes=dict(mu_d=[0.2, "0.3"]))), r"expected a number, got str"),
    (dict(design=dict(kind="grid", axes=dict(mass=[0.2, -1.0]))), r"mass must be > 0 \[kg\]"),
    (dict(fixed=dict(mu_s=-0.3)), r"fixed.mu_s: mu_s must be > 0"),
    (dict(fixed=dict(mass=float("inf"))), r"fixed.mass: must be finite"),
    (dict(fixed=dict(mu_d=0.3)), r"fixed.mu_d: .mu_d. is also a design axis"),
    (dict(design=dict(kind="grid", axes=dict(mu_d={"start": 0.1, "stop": 0.6}))),
     r"missing 'num'"),
    (dict(design=dict(kind="grid", axes=dict(mu_d={"start": 0.1, "stop": 0.6, "num": 2,
                                                   "steps": 3}))), r"unknown key\(s\) \['steps'\]"),
    (dict(design=dict(kind="random", axes=dict(mu_d={"low": 0.1, "high": 0.6}))),
     r"design.count: a random design needs count"),
    (dict(design=dict(kind="grid", count=5, axes={})), r"design.count: only for kind = 'random'"),
    (dict(design=dict(kind="grid", axes=dict(impulse=[0.1]))),
     r"parameter 'impulse' does not apply to task 'slide'"),
    (dict(design=dict(kind="grid", axes=dict(friction=[0.1]))), r"unknown parameter 'friction'"),
    (dict(fixed=dict(e_r=1.5)), r"does not apply to task 'slide'"),
    (dict(task="poke", design=dict(kind="grid", axes=dict(e_r=[0.0, 1.5])), fixed=dict(
        impulse=0.1)), r"e_r must be in \[0, 1\]"),
    (dict(task="poke", fixed=dict(angle=0.0), design={}), r"poke: needs impulse"),
    (dict(task="poke", fixed=dict(impulse=0.1, tool_speed=1.0), design={}),
     r"give impulse or tool_speed, not both"),
    (dict(model="fast", design=dict(kind="grid", axes=dict(length=[0.1, 0.2]))),
     r"model 'fast' reads a SlideTable built once .* length"),
    (dict(model="fast", fixed=dict(spread=0.5), design={}), r"model 'fast' .* spread"),
    (dict(design=dict(kind="grid", axes=dict(radius=[0.05]))), r"radius: only for cylinder"),
    (dict(object={"preset": "box9"}), r"object.preset: must be one of"),
    (dict(object={"shape": "box", "mass": -1.0}), r"object: mass must be"),
    (dict(object={"shape": "box", "mass": 0.3, "com_offset": [0.01, 0.0]},
          design=dict(kind="grid", axes=dict(length=[0.1, 0.2]))), r"centred CoM"),
    (dict(plan=dict(method="cem")), r"plan: options for task = 'plan' only"),
    (dict(task="plan", design={}, plan=dict(method="newton")), r"plan.method: must be one of"),
    (dict(task="plan", design={}, plan=dict(budget=dict(num_samples=0))), r"plan.budget.num_samples"),
    (dict(task="plan", design={}, plan=dict(budget=dict(population=8))), r"unknown key\(s\) \['population'\]"),
    (dict(design=dict(kind="grid", axes=dict(mu_d={"start": 0.1, "stop": 1, "num": 50000},
                                             vx={"start": 0, "stop": 1, "num": 50000}))),
     r"at most 2147483647 per sweep"),
]


@pytest.mark.parametrize("changes, match", BAD_CONFIGS)
def test_bad_configs_are_refused_with_the_key(changes, match):
  data = _config(**changes)
  for key, value in list(data.items()):
    if value is None:
      del data[key]
  with pytest.raises(sweep.ConfigError, match=match):
    sweep.parse_config(data)


def test_missing_task_and_file_errors(tmp_path):
  data = _config()
  del data["task"]
  with pytest.raises(sweep.ConfigError, match="missing 'task'"):
    sweep.parse_config(data)
  with pytest.raises(sweep.ConfigError, match="does not exist"):
    sweep.load_config(str(tmp_path / "nope.toml"))
  bad = tmp_path / "bad.toml"
  bad.write_text("task = poke\n")
  with pytest.raises(sweep.ConfigError, match="not valid TOML"):
    sweep.load_config(str(bad))


def test_example_configs_parse():
  folder = os.path.join(ROOT, "experiments")
  names = [n for n in os.listdir(folder) if n.startswith("sweep_") and n.endswith(".toml")]
  assert names
  for name in names:
    cfg = sweep.load_config(os.path.join(folder, name))
    assert cfg.num_cases > 0 and cfg.chunk_size > 0


def test_grid_order_and_auto_chunk_size():
  cfg = sweep.parse_config(_config())
  assert cfg.num_cases == 105 and cfg.num_chunks == 2
  rows = sweep.evaluate(cfg)
  np.testing.assert_array_equal(rows["case"], np.arange(105))
  # C order: omega fastest, then vx, then mu_d.
  np.testing.assert_allclose(rows["omega"][:3], [0.0, 2.0, -4.0])
  np.testing.assert_allclose(rows["vx"][:4], [-1.0, -1.0, -1.0, -2 / 3], rtol=1e-6)
  np.testing.assert_allclose(rows["mu_d"][[0, 20, 21]], [0.1, 0.1, 0.225], rtol=1e-6)
  auto = sweep.parse_config(_config(chunk_size="auto", design=dict(
      kind="grid", axes=dict(mu_d={"start": 0.1, "stop": 0.6, "num": 1000},
                             vx={"start": -1, "stop": 1, "num": 1000},
                             omega={"start": -5, "stop": 5, "num": 1000}))))
  per_row = 8 * len(sweep.columns(auto))
  assert auto.chunk_size * per_row <= sweep.config.AUTO_CHUNK_BYTES
  assert auto.chunk_size * per_row * 2 > sweep.config.AUTO_CHUNK_BYTES
  assert auto.chunk_size & (auto.chunk_size - 1) == 0  # splits evenly over 2^k devices
  assert sweep.parse_config(_config(chunk_size="auto")).chunk_size == 128  # >= 105 cases


# --------------------------------------------------------------------------
# Per-case objects and rows.


def test_scaled_box_matches_the_factory_and_jits():
  base = jp.TABLE_I["box1"]
  for support in ("corners", "uniform"):
    b = jp.box(0.21, (0.237, 0.199, 0.102), support=support)
    built = jax.jit(sweep.scaled_box)(b, jnp.float32(0.31), jnp.float32(0.12), jnp.float32(0.5))
    ref = jp.box(0.5, (0.31, 0.12, 0.102), support=support)
    for name in ("mass", "inertia", "size", "contour", "support_points", "support_weights"):
      np.testing.assert_allclose(getattr(built, name), getattr(ref, name), rtol=_BUILDER_RTOL,
                                 atol=1e-7, err_msg=f"{support} {name}")
    np.testing.assert_allclose(jp.spin_torque(built), jp.spin_torque(ref), rtol=1e-5)
  assert base.shape == "box"


def test_poke_rows_match_direct_calls():
  cfg = sweep.parse_config(dict(
      task="poke", model="energy", chunk_size=64, object={"preset": "box2"},
      design=dict(kind="random", count=50, seed=1, axes=dict(
          u={"low": 0.0, "high": 1.0}, angle={"low": -0.3, "high": 0.3},
          tool_speed={"low": 0.1, "high": 1.5}, mass={"low": 0.1, "high": 2.0, "log": True},
          length={"low": 0.1, "high": 0.4}, spread={"low": 0.5, "high": 1.0}, e_r=[0.0, 0.5])),
      fixed=dict(x0=0.4, theta0=0.3)))
  rows = sweep.evaluate(cfg)
  assert len(rows["case"]) == 50 and len(set(rows["e_r"].tolist())) == 2
  for i in (0, 17, 49):
    obj = jp.box(float(rows["mass"][i]), (float(rows["length"][i]), 0.145, 0.100))
    obj = obj.replace(support_points=obj.support_points * rows["spread"][i])
    point, normal = jp.contour_point(obj, rows["u"][i])
    magnitude = jp.delivered_impulse(rows["tool_speed"][i], obj.mass, 3.5, rows["e_r"][i])
    impulse = jp.impulse_from_angle(normal, jnp.asarray(magnitude), rows["angle"][i])
    rest = jp.poke(obj, jnp.array([0.4, 0.0, 0.3]), point, impulse, "energy")
    got = np.array([rows["x"][i], rows["y"][i], rows["theta"][i]])
    np.testing.assert_allclose(got, rest, rtol=2e-5, atol=1e-7)
    np.testing.assert_allclose(rows["impulse"][i], magnitude, rtol=1e-6)
    assert rows["in_cone"][i] == (abs(rows["angle"][i]) <= np.arctan(0.4))


def test_plan_rows_are_consistent_plans():
  cfg = sweep.parse_config(dict(
      task="plan", model="energy", chunk_size=6, object={"preset": "box1"},
      design=dict(kind="random", count=6, seed=2, axes=dict(
          gx={"low": 0.45, "high": 0.6}, gy={"low": -0.1, "high": 0.1},
          mu_d={"low": 0.2, "high": 0.5}, e_r=[0.0, 0.5])),
      fixed=dict(x0=0.5), plan=dict(method="random", max_pokes=2,
                                    budget=dict(num_samples=256))))
  rows = sweep.evaluate(cfg)
  error = np.hypot(rows["gx"] - rows["x"], rows["gy"] - rows["y"])
  np.testing.assert_allclose(rows["translation_error"], error, rtol=1e-5, atol=1e-7)
  assert set(rows["k"].tolist()) <= {1, 2}
  assert np.all(rows["total_impulse"] <= rows["k"] * rows["max_impulse"] * (1 + 1e-6))
  # eq. 15: restitution raises the deliverable impulse at the same tool speed.
  bound = jp.delivered_impulse(1.5, 0.21, 3.5, rows["e_r"])
  np.testing.assert_allclose(rows["max_impulse"], bound, rtol=1e-6)


# --------------------------------------------------------------------------
# Devices, resume, memory, hosts (subprocesses).

_DEVICE_CHECK = """
import json, numpy as np, jax
from jaxpoke import sweep
assert len(jax.devices()) == 4, jax.devices()
axes = dict(mu_d={"low": 0.1, "high": 0.6}, mass={"low": 0.1, "high": 1.0, "log": True})
def cfg(task, model, extra, fixed=None, count=1500, chunk=700, plan=None):
    data = dict(task=task, model=model, chunk_size=chunk, block_size=%(block)d,
                object={"preset": "box1"},
                design=dict(kind="random", count=count, seed=3, axes=dict(axes, **extra)),
                fixed=fixed or {})
    if plan:
        data["plan"] = plan
    return sweep.parse_config(data)
cases = {
  "slide_coupled_shapes": cfg("slide", "coupled", dict(
      vx={"low": -1, "high": 1}, omega={"low": -5, "high": 5}, length={"low": 0.1, "high": 0.3},
      spread={"low": 0.5, "high": 1.0})),
  "poke_energy": cfg("poke", "energy", dict(u={"low": 0, "high": 1}, angle={"low": -0.3, "high": 0.3},
                                        impulse={"low": 0.01, "high": 0.3})),
}
# Device counts compared per case (each count compiles once).
counts = {"slide_coupled_shapes": (1, 4), "poke_energy": (1, 2, 4)}
report = {}
for name, c in cases.items():
    rows = {n: sweep.evaluate(c, devices=jax.devices()[:n]) for n in counts[name]}
    four = rows[4]
    r = dict(rows=len(four["case"]))
    if 2 in rows:
        two = rows[2]
        r["same_2_4"] = all(np.array_equal(two[k], four[k]) for k in two)
    if 1 in rows:
        one = rows[1]
        r["close_1_4"] = all(np.allclose(one[k], four[k], rtol=%(rtol)g, atol=%(atol)g)
                             for k in one)
        r["same_1_4"] = all(np.array_equal(one[k], four[k]) for k in one)
        np.savez("%(out)s/" + name + ".npz", **one)
    report[name] = r
print(json.dumps(report))
"""


def test_same_rows_on_1_and_4_devices(tmp_path):
  out = _python(_DEVICE_CHECK % dict(out=str(tmp_path), block=64, rtol=_SINGLE_DEVICE_RTOL,
                                     atol=_SINGLE_DEVICE_ATOL), devices=4, timeout=300)
  report = json.loads(out.strip().splitlines()[-1])
  for name, r in report.items():
    assert r.get("same_2_4", True) and r.get("close_1_4", True), (name, r)
  assert report["poke_energy"]["same_2_4"]
  assert report["slide_coupled_shapes"]["rows"] == 1500
  # This process, a genuine single-device JAX, gets the 1-device mesh's bits.
  assert len(jax.devices()) == 1
  one = dict(np.load(tmp_path / "poke_energy.npz"))
  cfg = sweep.parse_config(dict(
      task="poke", model="energy", chunk_size=700, block_size=64, object={"preset": "box1"},
      design=dict(kind="random", count=1500, seed=3, axes=dict(
          mu_d={"low": 0.1, "high": 0.6}, mass={"low": 0.1, "high": 1.0, "log": True},
          u={"low": 0, "high": 1}, angle={"low": -0.3, "high": 0.3},
          impulse={"low": 0.01, "high": 0.3}))))
  here = sweep.evaluate(cfg, chunks=[0, 2])
  rows = np.r_[0:700, 1400:1500]
  for k, v in here.items():
    np.testing.assert_array_equal(v, one[k][rows], err_msg=k)


_RESUMABLE = dict(task="slide", model="coupled", chunk_size=256, block_size=64,
                  object={"preset": "box3"},
                  design=dict(kind="grid", axes=dict(
                      mu_d={"start": 0.1, "stop": 0.6, "num": 6},
                      vx={"start": -1.0, "stop": 1.0, "num": 40},
                      omega={"start": -6.0, "stop": 6.0, "num": 13})))

_SLOW_CHILD = """
import json, sys, time
from jaxpoke import sweep
cfg = sweep.parse_config(json.loads(sys.argv[1]))
# Slow the writer down so that the parent's kill lands mid-sweep.
sweep.run_sweep(cfg, sys.argv[2], progress=lambda report: time.sleep(0.25))
"""


def _manifest_lines(out):
  folder = os.path.join(out, "manifest")
  if not os.path.isdir(folder):
    return []
  lines = []
  for name in os.listdir(folder):
    with open(os.path.join(folder, name)) as f:
      lines += [json.loads(line) for line in f if line.strip()]
  return lines


def test_killed_sweep_resumes_without_loss_or_duplicates(tmp_path):
  out = str(tmp_path / "sweep")
  cfg = sweep.parse_config(_RESUMABLE)
  assert cfg.num_chunks == 13
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  child = subprocess.Popen([sys.executable, "-c", _SLOW_CHILD, json.dumps(_RESUMABLE), out],
                           env=env, cwd=ROOT, stderr=subprocess.PIPE, text=True)
  deadline = time.time() + 120
  while len(_manifest_lines(out)) < 3:
    assert child.poll() is None, child.stderr.read()[-2000:]
    assert time.time() < deadline, "the child wrote no chunks in time"
    time.sleep(0.02)
  child.send_signal(signal.SIGKILL)
  child.wait()
  before = {e["chunk"] for e in _manifest_lines(out)}
  assert 3 <= len(before) < cfg.num_chunks, before
  # Resume on 4 devices (another device count: the same rows).
  code = f"""
  import json
  from jaxpoke import sweep
  cfg = sweep.parse_config(json.loads({json.dumps(json.dumps(_RESUMABLE))}))
  status = sweep.run_sweep(cfg, {out!r})
  print(json.dumps(dict(written=status.written, skipped=status.skipped,
                        complete=status.complete, devices=status.devices)))
  """
  status = json.loads(_python(code, devices=4).strip().splitlines()[-1])
  assert status["complete"] and status["devices"] == 4
  assert set(status["written"]).isdisjoint(before)
  assert set(status["written"]) | before == set(range(cfg.num_chunks))
  assert status["skipped"] == len(before)
  rows = sweep.read_results(out)
  np.testing.assert_array_equal(rows["case"], np.arange(cfg.num_cases))  # none lost or doubled
  reference = sweep.evaluate(cfg)  # uninterrupted, in memory, 1 device
  killed_rows = np.isin(rows["case"] // cfg.chunk_size, sorted(before))
  for k, v in reference.items():
    # Chunks of the killed 1-device run: the same bits; of the 4-device resume:
    # within the 1-versus-N tolerance.
    np.testing.assert_array_equal(rows[k][killed_rows], v[killed_rows], err_msg=k)
    np.testing.assert_allclose(rows[k], v, rtol=_SINGLE_DEVICE_RTOL, atol=_SINGLE_DEVICE_ATOL,
                               err_msg=k)
  entries = _manifest_lines(out)
  assert sorted(e["chunk"] for e in entries) == list(range(cfg.num_chunks))
  assert os.path.exists(os.path.join(out, "COMPLETE"))
  assert not [n for n in os.listdir(os.path.join(out, "data")) if "tmp" in n]
  # Running again computes nothing.
  again = sweep.run_sweep(cfg, out)
  assert again.written == [] and again.complete


def test_leftovers_of_a_kill_are_cleaned_and_torn_chunks_recomputed(tmp_path):
  out = str(tmp_path / "s")
  cfg = sweep.parse_config(_config())
  sweep.run_sweep(cfg, out, max_chunks=1)
  data = os.path.join(out, "data")
  open(os.path.join(data, ".chunk-00000001.p0000.tmp123"), "wb").write(b"half a file")
  # A whole chunk file whose manifest line the kill tore off: verified, kept.
  with open(os.path.join(out, "manifest", "p0000.jsonl"), "r+") as f:
    f.truncate(10)
  status = sweep.run_sweep(cfg, out)
  assert status.written == [1] and status.complete
  assert not [n for n in os.listdir(data) if "tmp" in n]
  np.testing.assert_array_equal(sweep.read_results(out)["case"], np.arange(cfg.num_cases))


def test_resume_rebuilds_damaged_and_missing_chunks(tmp_path, caplog):
  out = str(tmp_path / "s")
  cfg = sweep.parse_config(_config(chunk_size=40))
  assert cfg.num_chunks >= 3
  first = sweep.run_sweep(cfg, out)
  assert first.complete and first.damaged == []
  reference = sweep.read_results(out)
  data = os.path.join(out, "data")
  # Chunk 0 cut short (a full disk, a copy cut short), chunk 1 altered in
  # place (same size), chunk 2 gone: each committed, with its manifest line.
  path0 = os.path.join(data, "chunk-00000000.parquet")
  whole = open(path0, "rb").read()
  open(path0, "wb").write(whole[:len(whole) // 2])
  path1 = os.path.join(data, "chunk-00000001.parquet")
  altered = bytearray(open(path1, "rb").read())
  altered[len(altered) // 2] ^= 0xFF
  open(path1, "wb").write(bytes(altered))
  os.remove(os.path.join(data, "chunk-00000002.parquet"))
  with caplog.at_level("WARNING", logger="jaxpoke.sweep"):
    status = sweep.run_sweep(cfg, out)
  assert status.complete and sorted(status.written) == [0, 1, 2]
  reasons = {d["chunk"]: d for d in status.damaged}
  assert "truncated" in reasons[0]["reason"] and "SHA-256" in reasons[1]["reason"]
  assert "missing" in reasons[2]["reason"] and reasons[2]["moved_to"] is None
  for chunk in (0, 1):
    # Set aside, not deleted.
    assert os.path.exists(reasons[chunk]["moved_to"])
    assert f"chunk {chunk}:" in caplog.text
  rows = sweep.read_results(out)
  for k, v in reference.items():
    np.testing.assert_array_equal(rows[k], v, err_msg=k)
  assert sweep.run_sweep(cfg, out).damaged == []


def test_out_dir_of_another_sweep_is_refused(tmp_path):
  out = str(tmp_path / "s")
  sweep.run_sweep(sweep.parse_config(_config()), out, max_chunks=1)
  other = sweep.parse_config(_config(chunk_size=50))
  with pytest.raises(ValueError, match="holds a different sweep"):
    sweep.run_sweep(other, out)
  status = sweep.run_sweep(other, out, overwrite=True)
  assert status.complete and len(status.written) == other.num_chunks


_BIG = """
import json, resource, sys
from jaxpoke import sweep

def peak_rss():
  # VmHWM: this process's own peak. ru_maxrss also keeps the peak of the
  # process it was forked from across exec (Linux), 4.5 GB under xdist.
  try:
    with open("/proc/self/status") as f:
      return next(int(l.split()[1]) for l in f if l.startswith("VmHWM:")) * 1024
  except (OSError, StopIteration):
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024

cfg = sweep.parse_config(dict(
    task="slide", model="energy", chunk_size=1 << 17, object={"preset": "box1"},
    design=dict(kind="grid", axes=dict(mu_d={"start": 0.1, "stop": 0.6, "num": 1000},
                                       vx={"start": -1, "stop": 1, "num": 1000},
                                       omega={"start": -5, "stop": 5, "num": 1000}))))
full = cfg.num_cases * 8 * len(sweep.columns(cfg))
# One chunk through run_sweep first: every compilation and the writer's
# buffers are then in the baseline (evaluating a chunk alone left out up to
# 110 MB that the first written chunk added once).
sweep.run_sweep(cfg, sys.argv[1], max_rows=cfg.chunk_size)
base = peak_rss()
status = sweep.run_sweep(cfg, sys.argv[1], max_rows=6 * cfg.chunk_size)  # 6 more
peak = peak_rss()
print(json.dumps(dict(full=full, chunk=cfg.chunk_size, base=base, peak=peak,
                      rows=status.rows_written, complete=status.complete)))
"""


def test_memory_stays_bounded_on_a_sweep_larger_than_memory(tmp_path):
  proc = subprocess.run([sys.executable, "-c", _BIG, str(tmp_path / "big")], cwd=ROOT,
                        capture_output=True, text=True, timeout=200,
                        env=dict(os.environ, JAX_PLATFORMS="cpu"))
  assert proc.returncode == 0, proc.stderr[-3000:]
  r = json.loads(proc.stdout.strip().splitlines()[-1])
  assert r["full"] > 50e9  # 1e9 rows: far beyond this machine's 24 GB
  assert r["rows"] == 6 * r["chunk"] and not r["complete"]
  chunk_bytes = r["chunk"] * 8 * 8
  # Six more chunks written; the peak grew by a few chunks' worth at most.
  assert r["peak"] - r["base"] < 8 * chunk_bytes + 64e6, r
  # The JAX runtime alone takes 1-3 GB depending on the environment; the
  # whole sweep would need 112 GB.
  assert r["peak"] < 4e9, r


def test_cli_progress_bar_and_results(tmp_path, capsys):
  config = tmp_path / "tiny.toml"
  config.write_text(textwrap.dedent("""
      task = "poke"
      model = "energy"
      chunk_size = 40
      [object]
      preset = "box1"
      [design.axes]
      mu_d = {start = 0.2, stop = 0.5, num = 4}
      impulse = [0.05, 0.1, 0.2]
      u = {start = 0.0, stop = 1.0, num = 10, endpoint = false}
      [fixed]
      angle = 0.1
      """))
  parser = argparse.ArgumentParser(prog="jaxpoke")
  sub = parser.add_subparsers(dest="command")
  add_common(sweep.add_parser(sub))
  args = parser.parse_args(["sweep", str(config), "--out", str(tmp_path / "o")])
  assert args.run(args) == 0
  out = capsys.readouterr()
  assert "3/3 chunks" in out.err and "ETA" in out.err and "cases/s" in out.err
  assert "wrote 3 chunk(s)" in out.out and "complete" in out.out
  rows = sweep.read_results(str(tmp_path / "o"))
  assert len(rows["case"]) == 120 and rows["in_cone"].all()
  meta = sweep.read_meta(str(tmp_path / "o"))
  assert meta["num_chunks"] == 3 and meta["columns"]["rotation_gain"] == "float"
  bad = tmp_path / "bad.toml"
  bad.write_text('task = "poke"\n[object]\npreset = "box1"\n[fixed]\nimpulse = -1.0\n')
  with pytest.raises(InputError, match=r"fixed.impulse: impulse must be >= 0"):
    args = parser.parse_args(["sweep", str(bad), "--no-progress"])
    args.run(args)
  # --no-progress hides the bar, not the summary.
  args = parser.parse_args(["sweep", str(config), "--out", str(tmp_path / "o"), "--no-progress"])
  assert args.run(args) == 0
  out = capsys.readouterr()
  assert "3 already on disk" in out.out and "complete" in out.out and "ETA" not in out.err


def test_two_hosts_write_their_own_chunks(tmp_path):
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
  out = str(tmp_path / "hosts")
  cfg_data = _config(chunk_size=20)
  config = tmp_path / "hosts.toml"
  config.write_text(_toml(cfg_data))
  launcher = os.path.join(ROOT, "experiments", "sweep_launch.py")
  procs = []
  for index in range(2):
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
               JAX_NUM_PROCESSES="2", JAX_PROCESS_ID=str(index))
    procs.append(subprocess.Popen([sys.executable, launcher, str(config), "--out", out, "--json",
                                   "--no-progress"],
                                  env=env, cwd=ROOT, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True))
  reports = []
  for p in procs:
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 0, stderr[-3000:]
    reports.append(json.loads(stdout))
  cfg = sweep.parse_config(cfg_data)
  assert [r["process_count"] for r in reports] == [2, 2]
  by_index = {r["process_index"]: r["written"] for r in reports}
  assert by_index[0] == list(range(0, cfg.num_chunks, 2))
  assert by_index[1] == list(range(1, cfg.num_chunks, 2))
  rows = sweep.read_results(out)
  for k, v in sweep.evaluate(cfg).items():
    np.testing.assert_array_equal(rows[k], v, err_msg=k)
  hosts = {e["process"] for e in _manifest_lines(out)}
  assert hosts == {0, 1}


def test_init_distributed_checks_the_environment():
  assert sweep.init_distributed({}) == (0, 1)
  with pytest.raises(ValueError, match="JAX_NUM_PROCESSES, JAX_PROCESS_ID missing"):
    sweep.init_distributed({"JAX_COORDINATOR_ADDRESS": "127.0.0.1:1"})
  with pytest.raises(ValueError, match="JAX_PROCESS_ID must be in"):
    sweep.init_distributed({"JAX_COORDINATOR_ADDRESS": "127.0.0.1:1", "JAX_NUM_PROCESSES": "2",
                            "JAX_PROCESS_ID": "2"})
