"""experiments/bench_compile.py's sequential kernel count on programs whose count is known."""

import importlib.util
import pathlib

import jax
import jax.numpy as jnp
import pytest

_PATH = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "bench_compile.py"
_spec = importlib.util.spec_from_file_location("bench_compile", _PATH)
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)
sequential_kernels = bench.sequential_kernels


def _hlo(f, *args):
  return jax.jit(f).lower(*args).compile().as_text()


def _loop(n):
  return lambda x: jax.lax.fori_loop(0, n, lambda i, x: jnp.sin(x) * 2 + 1, x)


HANDWRITTEN = """
HloModule m

%fused (p: f32[4]) -> f32[4] {
  %p = f32[4]{0} parameter(0)
  ROOT %s = f32[4]{0} sine(%p)
}

%body (t: (s32[], f32[4])) -> (s32[], f32[4]) {
  %t = (s32[], f32[4]{0}) parameter(0)
  %x = f32[4]{0} get-tuple-element(%t), index=1
  %i = s32[] get-tuple-element(%t), index=0
  %f = f32[4]{0} fusion(%x), kind=kLoop, calls=%fused
  %g = f32[4]{0} fusion(%f), kind=kLoop, calls=%fused
  ROOT %r = (s32[], f32[4]{0}) tuple(%i, %g)
}

%cond (t: (s32[], f32[4])) -> pred[] {
  %t = (s32[], f32[4]{0}) parameter(0)
  %i = s32[] get-tuple-element(%t), index=0
  %c = s32[] constant(7)
  ROOT %lt = pred[] compare(%i, %c), direction=LT
}

%a (t: (f32[4])) -> (f32[4]) {
  %t = (f32[4]{0}) parameter(0)
  %x = f32[4]{0} get-tuple-element(%t), index=0
  %f = f32[4]{0} fusion(%x), kind=kLoop, calls=%fused
  ROOT %r = (f32[4]{0}) tuple(%f)
}

%b (t: (f32[4])) -> (f32[4]) {
  %t = (f32[4]{0}) parameter(0)
  %x = f32[4]{0} get-tuple-element(%t), index=0
  %f = f32[4]{0} fusion(%x), kind=kLoop, calls=%fused
  %g = f32[4]{0} fusion(%f), kind=kLoop, calls=%fused
  %h = f32[4]{0} custom-call(%g), custom_call_target="x"
  ROOT %r = (f32[4]{0}) tuple(%h)
}

ENTRY %main (x: f32[4], k: s32[]) -> f32[4] {
  %x = f32[4]{0} parameter(0)
  %k = s32[] parameter(1)
  %z = s32[] constant(0)
  %t = (s32[], f32[4]{0}) tuple(%z, %x)
  %w = (s32[], f32[4]{0}) while(%t), condition=%cond, body=%body, backend_config={"known_trip_count":{"n":"7"}}
  %u = (s32[], f32[4]{0}) while(%t), condition=%cond, body=%body
  %y = f32[4]{0} get-tuple-element(%w), index=1
  %yt = (f32[4]{0}) tuple(%y)
  %c = (f32[4]{0}) conditional(%k, %yt, %yt), branch_computations={%a, %b}
  %o = f32[4]{0} get-tuple-element(%c), index=0
  ROOT %q = f32[4]{0} bitcast(%o)
}
"""


def test_handwritten_module():
  # Known loop: 7 x (2 fusions + 1 compare); unknown loop: once (3), flagged;
  # conditional: its costlier branch (3); the rest is free.
  out = sequential_kernels(HANDWRITTEN)
  assert out["count"] == 7 * 3 + 3 + 3
  assert out["unknown_trip_loops"] == 1 and out["loops"] == 2
  assert out["by_opcode"] == {"fusion": 7 * 2 + 2 + 2, "compare": 7 + 1, "custom-call": 1}


def test_fori_loop_scales_with_its_trip_count():
  x = jnp.ones(8)
  counts = {n: sequential_kernels(_hlo(_loop(n), x)) for n in (10, 11, 20)}
  per_iteration = counts[11]["count"] - counts[10]["count"]
  assert per_iteration >= 1  # the fused update at least
  assert counts[20]["count"] - counts[10]["count"] == 10 * per_iteration
  assert all(c["unknown_trip_loops"] == 0 and c["loops"] == 1 for c in counts.values())
  # Outside the loop only a few copies: the count is the loop's.
  assert counts[10]["count"] - 10 * per_iteration <= 4


def test_nested_loops_multiply():
  def nest(n):
    inner = lambda j, y: jnp.cos(y) * 3  # noqa: E731
    return lambda x: jax.lax.fori_loop(0, n, lambda i, x: jax.lax.fori_loop(0, 5, inner, x), x)

  x = jnp.ones(8)
  c3, c6 = (sequential_kernels(_hlo(nest(n), x))["count"] for n in (3, 6))
  per_outer = (c6 - c3) // 3
  assert c6 - c3 == 3 * per_outer and per_outer >= 5  # 5 inner iterations at least


def test_dynamic_while_is_counted_once_and_flagged():
  f = lambda x: jax.lax.while_loop(lambda x: x.sum() < 100, lambda x: x * 2, x)  # noqa: E731
  out = sequential_kernels(_hlo(f, jnp.ones(8)))
  assert out["unknown_trip_loops"] == 1 and 1 <= out["count"] <= 5


def test_straight_line_and_no_entry():
  assert sequential_kernels(_hlo(lambda x: x + 1, jnp.ones(3)))["count"] == 1
  with pytest.raises(ValueError):
    sequential_kernels("HloModule empty\n")


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the rolled threefry loop is CPU's")
def test_rng_loop_is_one_kernel_in_the_gpu_estimate():
  out = sequential_kernels(_hlo(lambda k: jax.random.normal(k, (64, 3)), jax.random.key(0)))
  assert out["rng_loops"] == 1 and out["loops"] == 1
  assert out["gpu_estimate"] < out["count"] - 5 * 1  # five rounds became one kernel


def test_loop_breakdown_names_the_loop_and_its_trips():
  x = jnp.ones(8)
  rows = bench.loop_breakdown(_hlo(_loop(10), x))
  assert len(rows) == 1 and rows[0]["trip"] == 10 and rows[0]["executions"] == 1
  assert rows[0]["total"] == 10 * rows[0]["per_iteration"]
  assert "test_bench_compile.py" in rows[0]["source"]
