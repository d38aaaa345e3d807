"""Latency options: taken on a CPU, refused quietly where unknown, the same results."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpoke import compiler
from jaxpoke.programs import Program


@pytest.fixture
def fresh_options(monkeypatch):
  compiler.latency_options.cache_clear()
  yield monkeypatch
  compiler.latency_options.cache_clear()


def test_a_cpu_compiles_for_latency_with_the_llvm_emitters(fresh_options):
  if jax.default_backend() != "cpu":
    pytest.skip("the options are a CPU's")
  assert compiler.latency_options() == compiler.LATENCY_CPU_OPTIONS


def test_the_defaults_can_be_asked_for(fresh_options):
  fresh_options.setenv("JAXPOKE_XLA_DEFAULTS", "1")
  assert compiler.latency_options() is None


def test_an_option_the_jaxlib_does_not_know_leaves_xla_defaults(fresh_options):
  fresh_options.setattr(compiler, "LATENCY_CPU_OPTIONS", {"xla_no_such_option_here": True})
  assert compiler.latency_options() is None


def _loop(x):
  # A loop of reductions and transcendental functions: the emitters differ here.
  def body(_, y):
    return jnp.sin(y) * jnp.cos(y[::-1]) + jnp.sum(y * y) / y.size
  return jax.lax.fori_loop(0, 20, body, x)


def test_a_latency_program_computes_what_xla_defaults_compute(tmp_path, monkeypatch):
  monkeypatch.setenv("JAXPOKE_CACHE_DIR", str(tmp_path))
  x = jnp.linspace(-1.0, 1.0, 257)
  quick = Program("test-latency", _loop, latency=True)
  plain = Program("test-latency", _loop, latency=False)
  np.testing.assert_allclose(np.asarray(quick(x)), np.asarray(jax.jit(_loop)(x)), rtol=1e-5,
                             atol=1e-6)
  np.testing.assert_array_equal(np.asarray(plain(x)), np.asarray(jax.jit(_loop)(x)))
  # Stored apart: a latency program is not loaded for a throughput one.
  assert len(list((tmp_path / "programs").glob("test-latency-*.xla"))) == 2
