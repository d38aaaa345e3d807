"""jaxpoke's XLA options: taken on a CPU, refused quietly where unknown, same results."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpoke as jp
from jaxpoke import compiler


@pytest.fixture
def fresh_options(monkeypatch):
  compiler.compiler_options.cache_clear()
  yield monkeypatch
  compiler.compiler_options.cache_clear()


def test_a_cpu_compiles_with_the_llvm_emitters(fresh_options):
  if jax.default_backend() != "cpu":
    pytest.skip("the options are a CPU's")
  assert compiler.compiler_options() == compiler.CPU_COMPILER_OPTIONS


def test_the_defaults_can_be_asked_for(fresh_options):
  fresh_options.setenv("JAXPOKE_XLA_DEFAULTS", "1")
  assert compiler.compiler_options() is None


def test_an_option_the_jaxlib_does_not_know_leaves_xla_defaults(fresh_options):
  fresh_options.setattr(compiler, "CPU_COMPILER_OPTIONS", {"xla_no_such_option_here": True})
  if jax.default_backend() == "cpu":
    assert compiler.compiler_options() is None


def test_jit_takes_static_arguments_and_matches_jax_jit():
  @compiler.jit(static_argnums=1)
  def power(x, n):
    return jnp.sum(jnp.sin(x) ** n)

  x = jnp.linspace(0.0, 3.0, 101)
  assert float(power(x, 3)) == pytest.approx(float(jnp.sum(jnp.sin(x) ** 3)), rel=1e-6)
  assert float(power(x, 2)) == pytest.approx(float(jnp.sum(jnp.sin(x) ** 2)), rel=1e-6)


def test_the_models_agree_with_xla_defaults(fresh_options):
  # The same slides compiled with XLA's defaults: the options change how
  # XLA emits code, not what it computes (float rounding aside).
  obj = jp.TABLE_I["box1"]
  twists = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (64, 3)) * (0.4, 0.4, 3.0),
                       jnp.float32)
  table = jp.friction.slide_table_for(obj)
  ours = {m: np.asarray(jp.slide(obj, twists, m)) for m in ("energy", "coupled")}
  ours["fast"] = np.asarray(jp.slide(obj, twists, table))
  defaults = {
    "energy": jax.jit(jp.friction.slide_energy)(obj, twists),
    "coupled": jax.jit(jp.friction.slide_coupled)(obj, twists),
    "fast": jax.jit(jp.friction.slide_fast)(obj, twists, table),
  }
  for model, rest in defaults.items():
    np.testing.assert_allclose(ours[model], np.asarray(rest), rtol=1e-5, atol=1e-7,
                               err_msg=model)
