"""Compiled programs and slide tables on disk: reused only where valid, identical when reused."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpoke as jp
from jaxpoke import friction, programs
from jaxpoke.programs import Program


@pytest.fixture
def cache(tmp_path, monkeypatch):
  monkeypatch.setenv("JAXPOKE_CACHE_DIR", str(tmp_path))
  monkeypatch.delenv("JAXPOKE_PROGRAM_CACHE", raising=False)
  return tmp_path


def _solve(a, b):
  # jnp.linalg.solve is a LAPACK call on a CPU: the case that needs LAPACK
  # loaded before a stored executable runs.
  return jnp.linalg.solve(a @ a.T + jnp.eye(a.shape[0]), b), jnp.sin(b).sum()


def test_a_stored_program_loads_and_gives_the_jitted_result(cache):
  a = jnp.arange(16.0).reshape(4, 4) / 10
  b = jnp.arange(4.0)
  first = Program("test-solve", _solve, "v1")
  expected = jax.jit(_solve)(a, b)
  out = first(a, b)
  stored = list((cache / "programs").glob("test-solve-*.xla"))
  assert len(stored) == 1
  again = Program("test-solve", _solve, "v1")  # a new process's program: reads the file
  loaded = again(a, b)
  for x, y, z in zip(jax.tree.leaves(expected), jax.tree.leaves(out), jax.tree.leaves(loaded)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(np.asarray(x), np.asarray(z))
  # Other options or other shapes are other programs.
  Program("test-solve", _solve, "v2")(a, b)
  again(a[:3, :3], b[:3])
  assert len(list((cache / "programs").glob("test-solve-*.xla"))) == 3


def test_a_program_loads_in_a_new_process_that_never_lowered_lapack(cache):
  # A fresh process that only loads the stored program (no LAPACK lowering
  # of its own) must run it: without loading LAPACK first it crashed.
  script = (
    "import jax.numpy as jnp, numpy as np, sys; sys.path.insert(0, %r); "
    "from test_programs import _solve; from jaxpoke.programs import Program; "
    "out = Program('test-solve', _solve, 'v1')(jnp.arange(16.0).reshape(4, 4) / 10, "
    "jnp.arange(4.0)); print(np.asarray(out[0]).tolist())"
  ) % os.path.dirname(__file__)
  env = dict(os.environ, JAXPOKE_CACHE_DIR=str(cache), JAX_PLATFORMS="cpu")
  runs = [subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                         timeout=300) for _ in range(2)]
  for run in runs:
    assert run.returncode == 0, run.stderr[-2000:]
  assert runs[0].stdout == runs[1].stdout
  assert len(list((cache / "programs").glob("test-solve-*.xla"))) == 1


def test_an_unreadable_program_file_is_compiled_again(cache, caplog):
  a, b = jnp.eye(3), jnp.ones(3)
  Program("test-solve", _solve, "v1")(a, b)
  (path,) = (cache / "programs").glob("test-solve-*.xla")
  path.write_bytes(path.read_bytes()[:1000])  # a copy cut short
  with caplog.at_level("WARNING", logger="jaxpoke.programs"):
    out = Program("test-solve", _solve, "v1")(a, b)
  assert "unreadable" in caplog.text
  np.testing.assert_array_equal(np.asarray(out[0]), np.asarray(jax.jit(_solve)(a, b)[0]))
  assert path.stat().st_size > 1000  # stored again whole


def test_the_program_cache_can_be_turned_off(cache, monkeypatch):
  monkeypatch.setenv("JAXPOKE_PROGRAM_CACHE", "0")
  out = Program("test-solve", _solve, "v1")(jnp.eye(2), jnp.ones(2))
  np.testing.assert_allclose(np.asarray(out[0]), 0.5)
  assert not (cache / "programs").exists()


def test_a_program_traces_under_the_callers_transformations(cache):
  program = Program("test-square", lambda x: jnp.sum(x * x))
  grad = jax.jit(jax.grad(program))(jnp.arange(3.0))
  np.testing.assert_allclose(np.asarray(grad), [0.0, 2.0, 4.0])
  assert np.asarray(jax.vmap(program)(jnp.ones((2, 3)))).tolist() == [3.0, 3.0]


def test_the_program_key_covers_source_and_environment(cache, monkeypatch):
  program = Program("test-square", lambda x: x * x)
  path = program._path("signature")
  assert path != Program("test-square", lambda x: x * x, "other")._path("signature")
  monkeypatch.setitem(programs._environment(), "source", "edited")
  assert program._path("signature") != path
  monkeypatch.setitem(programs._environment(), "xla_flags", "--other")
  assert program._path("signature") != path


def test_a_stored_slide_table_is_the_built_one(cache, monkeypatch):
  obj = jp.box(mass=0.3, size=(0.11, 0.07, 0.05), mu_d=0.33, support="corners")
  monkeypatch.setattr(friction, "_TABLES", {})
  built = friction.slide_table_for(obj)
  (path,) = (cache / "slide_tables").glob("*.npz")
  monkeypatch.setattr(friction, "_TABLES", {})
  loaded = friction.slide_table_for(obj)  # from the file
  reference = friction.build_slide_table(obj)
  for field in ("values", "cells", "gyration", "log_sigma"):
    np.testing.assert_array_equal(np.asarray(getattr(loaded, field)),
                                  np.asarray(getattr(reference, field)))
    np.testing.assert_array_equal(np.asarray(getattr(built, field)),
                                  np.asarray(getattr(reference, field)))
  # A file cut short is rebuilt, not read.
  path.write_bytes(path.read_bytes()[:500])
  monkeypatch.setattr(friction, "_TABLES", {})
  rebuilt = friction.slide_table_for(obj)
  np.testing.assert_array_equal(np.asarray(rebuilt.cells), np.asarray(reference.cells))
  # Another friction is another table (the load transfer depends on mu_d).
  friction.slide_table_for(obj.replace(mu_d=jnp.float32(0.4)))
  assert len(list((cache / "slide_tables").glob("*.npz"))) == 2


def test_a_plan_from_a_stored_program_is_the_compiled_plan(cache):
  box = jp.TABLE_I["box1"]
  start, goal = jnp.array([0.45, -0.1, 0.0]), jnp.array([0.6, 0.1, 0.8])
  plan_module = sys.modules["jaxpoke.planning.plan"]
  plan_module._compiled.cache_clear()
  first = jp.plan(box, start, goal, method="cem", budget=dict(num_samples=16, iterations=2))
  assert list((cache / "programs").glob("plan-cem-*.xla"))
  plan_module._compiled.cache_clear()  # as a new process: the program is read from disk
  traces = jp.planning.trace_count()
  loaded = jp.plan(box, start, goal, method="cem", budget=dict(num_samples=16, iterations=2))
  assert jp.planning.trace_count() == traces
  for x, y in zip(jax.tree.leaves(first), jax.tree.leaves(loaded)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_inputs_on_another_device_get_their_own_program(cache):
  # An executable is compiled for where its inputs live: the same shapes on
  # another device are another program, not an error or a silent copy.
  script = (
    "import jax, jax.numpy as jnp, numpy as np; from jaxpoke.programs import Program; "
    "p = Program('test-twice', lambda x: 2 * x); d0, d1 = jax.devices()[:2]; "
    "a = p(jax.device_put(jnp.arange(3.0), d0)); b = p(jax.device_put(jnp.arange(3.0), d1)); "
    "assert a.devices() == {d0} and b.devices() == {d1}, (a.devices(), b.devices()); "
    "print(np.asarray(a).tolist(), np.asarray(b).tolist())"
  )
  env = dict(os.environ, JAXPOKE_CACHE_DIR=str(cache), JAX_PLATFORMS="cpu",
             XLA_FLAGS="--xla_force_host_platform_device_count=2")
  runs = [subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                         timeout=300) for _ in range(2)]  # the second loads both from disk
  for run in runs:
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip() == "[0.0, 2.0, 4.0] [0.0, 2.0, 4.0]"
  assert len(list((cache / "programs").glob("test-twice-*.xla"))) == 2
