"""Sweep configuration: the TOML schema, its validation, `SweepConfig` and its columns.

A config names a task, a design over parameters and the fixed values of the
others. Every error names the key (``design.axes.mu_d``) and what is allowed.
See `jaxpoke.sweep` for an example file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from typing import Any

import numpy as np

from jaxpoke.friction import MODELS
from jaxpoke.objects import TABLE_I, from_dict
from jaxpoke.planning import DEFAULT_BUDGETS, METHODS

TASKS = ("slide", "poke", "plan")
DESIGNS = ("grid", "random")
DTYPES = ("float32", "float64")

# Parameter name -> (constraint, unit, meaning). Constraints: "positive" > 0,
# "nonneg" >= 0, "unit" in [0, 1], "any" finite.
PARAMS: dict[str, tuple[str, str, str]] = {
    # The object (every task).
    "mass": ("positive", "kg", "mass; inertia scales with it (sqrt(I/m) kept)"),
    "length": ("positive", "m", "box footprint L (box objects with a centred CoM)"),
    "width": ("positive", "m", "box footprint W (box objects with a centred CoM)"),
    "radius": ("positive", "m", "cylinder radius (cylinder objects with a centred CoM)"),
    "spread": ("positive", "1", "support points scaled about the CoM (1: the object's own)"),
    "mu_d": ("positive", "1", "dynamic friction with the table"),
    "mu_s": ("positive", "1", "static friction of the tool on the object (the cone)"),
    # slide: a post-impact body-frame twist.
    "vx": ("any", "m/s", "body-frame twist, x"),
    "vy": ("any", "m/s", "body-frame twist, y"),
    "omega": ("any", "rad/s", "body-frame twist, spin"),
    # poke: where and how hard.
    "u": ("any", "1", "contour parameter (taken modulo 1)"),
    "angle": ("any", "rad", "impulse angle from the inward normal"),
    "impulse": ("nonneg", "N s", "impulse magnitude"),
    "tool_speed": ("nonneg", "m/s", "tool speed before impact (eq. 15 gives the impulse)"),
    "e_r": ("unit", "1", "restitution of the tool-object impact"),
    "directional_mass": ("positive", "kg", "robot's directional effective mass lambda"),
    "corner_margin": ("nonneg", "m", "poke points keep this far from polygon corners"),
    # poses.
    "x0": ("any", "m", "world start pose x"),
    "y0": ("any", "m", "world start pose y"),
    "theta0": ("any", "rad", "world start pose theta"),
    "gx": ("any", "m", "world goal pose x"),
    "gy": ("any", "m", "world goal pose y"),
    "gtheta": ("any", "rad", "world goal pose theta"),
}
OBJECT_PARAMS = ("mass", "length", "width", "radius", "spread", "mu_d", "mu_s")
TASK_PARAMS = {
    "slide": OBJECT_PARAMS + ("vx", "vy", "omega"),
    "poke": OBJECT_PARAMS + ("u", "angle", "impulse", "tool_speed", "e_r", "directional_mass",
                             "corner_margin", "x0", "y0", "theta0"),
    "plan": OBJECT_PARAMS + ("x0", "y0", "theta0", "gx", "gy", "gtheta", "tool_speed", "e_r",
                             "directional_mass"),
}
# Parameters that change the shape or the support: the "fast" model's table
# is built once for the base object, so it cannot follow them.
SHAPE_PARAMS = ("length", "width", "radius", "spread")
# Defaults of the non-object parameters (object ones default to the object's).
DEFAULTS = {"vx": 0.0, "vy": 0.0, "omega": 0.0, "u": 0.0, "angle": 0.0, "e_r": 0.0,
            "directional_mass": 3.5, "corner_margin": 0.0, "x0": 0.0, "y0": 0.0,
            "theta0": 0.0, "gx": 0.0, "gy": 0.0, "gtheta": 0.0, "spread": 1.0}
# Planning defaults follow jaxpoke.planning (tool speed 1.5 m/s, eq. 15).
PLAN_DEFAULT_TOOL_SPEED = 1.5
# Output name -> column kind ("float", "int", "bool"), per task; a row holds them
# after the parameters. tasks.py computes them.
OUTPUTS = {
    "slide": dict(dx="float", dy="float", dtheta="float", distance="float"),
    "poke": dict(vx="float", vy="float", omega="float", dx="float", dy="float",
                 dtheta="float", distance="float", x="float", y="float", theta="float",
                 rotation_gain="float", in_cone="bool"),
    "plan": dict(k="int", cost="float", translation_error="float", rotation_error="float",
                 violation="float", reachable="bool", x="float", y="float", theta="float",
                 total_impulse="float", max_impulse="float", u0="float", alpha0="float",
                 magnitude0="float"),
}

TOP_KEYS = {"task", "model", "chunk_size", "block_size", "dtype", "object", "design", "fixed",
            "plan", "name"}
DESIGN_KEYS = {"kind", "axes", "count", "seed"}
PLAN_KEYS = {"method", "max_pokes", "symmetry", "seed", "tolerance", "budget", "workspace",
             "max_impulse", "cone_fraction", "weights"}
# Most cases one sweep may hold: case indices are int32 on the device.
MAX_CASES = 2**31 - 1
# Output budget of one chunk for chunk_size = "auto" [bytes]: a chunk's
# columns in host memory, plus the same again while Parquet encodes it.
AUTO_CHUNK_BYTES = 64 * 2**20


class ConfigError(ValueError):
  """A sweep config that cannot run; the message names the key."""


@dataclasses.dataclass(frozen=True)
class Axis:
  """One design axis.

  kind "values": `values` listed (grid) or drawn uniformly (random);
  "uniform": drawn in [low, high) (random only), on a log scale if `log`.
  """

  name: str
  kind: str
  values: tuple[float, ...] = ()
  low: float = 0.0
  high: float = 0.0
  log: bool = False


@dataclasses.dataclass(frozen=True)
class SweepConfig:
  """A validated sweep (build with `parse_config` or `load_config`).

  Attributes:
    task: "slide", "poke" or "plan".
    model: friction model, one of MODELS.
    object: factory spec or {"preset": name} of the base object.
    design: "grid" or "random".
    axes: the varied parameters, in order (grid: the last varies fastest).
    count: number of cases of a random design.
    seed: seed of a random design.
    fixed: parameter -> value for the parameters that do not vary.
    chunk_size: cases per chunk file (int), resolved from "auto".
    block_size: cases per device per step, or None for the backend's default.
    dtype: "float32" or "float64" (float64 needs jax_enable_x64).
    plan: planner options (task "plan").
    raw: the normalised config as a dict (what the fingerprint hashes).
  """

  task: str
  model: str
  object: dict
  design: str
  axes: tuple[Axis, ...]
  count: int
  seed: int
  fixed: dict
  chunk_size: int
  block_size: int | None
  dtype: str
  plan: dict
  raw: dict
  shape: str = "box"

  @property
  def num_cases(self) -> int:
    if self.design == "random":
      return self.count
    return int(np.prod([len(a.values) for a in self.axes], dtype=np.int64))

  @property
  def num_chunks(self) -> int:
    return -(-self.num_cases // self.chunk_size)

  @property
  def params(self) -> tuple[str, ...]:
    """Every parameter column of this task, in PARAMS order."""
    return tuple(p for p in TASK_PARAMS[self.task] if p in self.active_params)

  @property
  def active_params(self) -> set:
    names = set(TASK_PARAMS[self.task])
    if self.shape != "box":
      names -= {"length", "width"}
    if self.shape != "cylinder":
      names -= {"radius"}
    if self.task in ("poke", "plan"):
      # impulse and tool_speed: one is given, the other is an output column.
      names -= {"impulse", "tool_speed"}
      given = {a.name for a in self.axes} | set(self.fixed)
      if self.task == "poke":
        names |= {"impulse"} if "impulse" in given else {"tool_speed"}
      else:
        names |= {"tool_speed"}
    return names

  def varies(self, name: str) -> bool:
    return any(a.name == name for a in self.axes)

  def fingerprint(self) -> str:
    """sha256 of the normalised config: a resumed sweep must match it."""
    text = json.dumps(self.raw, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def load_config(path: str) -> SweepConfig:
  """Reads and validates a TOML sweep config."""
  try:
    with open(path, "rb") as f:
      data = tomllib.load(f)
  except FileNotFoundError:
    raise ConfigError(f"config file {path!r} does not exist") from None
  except tomllib.TOMLDecodeError as e:
    raise ConfigError(f"{path}: not valid TOML: {e}") from None
  return parse_config(data)


def _where(path: str) -> str:
  return path or "config"


def _number(path: str, value: Any) -> float:
  if isinstance(value, bool) or not isinstance(value, (int, float)):
    raise ConfigError(f"{path}: expected a number, got {type(value).__name__} {value!r}")
  v = float(value)
  if not math.isfinite(v):
    raise ConfigError(f"{path}: must be finite, got {value!r}")
  return v


def _integer(path: str, value: Any, minimum: int) -> int:
  if isinstance(value, bool) or not isinstance(value, int):
    raise ConfigError(f"{path}: expected an integer, got {type(value).__name__} {value!r}")
  if value < minimum:
    raise ConfigError(f"{path}: must be >= {minimum}, got {value}")
  return value


def _choice(path: str, value: Any, allowed: tuple) -> str:
  if value not in allowed:
    raise ConfigError(f"{path}: must be one of {', '.join(map(repr, allowed))}, got {value!r}")
  return value


def _table(path: str, value: Any) -> dict:
  if not isinstance(value, dict):
    raise ConfigError(f"{path}: expected a table, got {type(value).__name__} {value!r}")
  return value


def _no_unknown(path: str, table: dict, allowed: set) -> None:
  unknown = set(table) - allowed
  if unknown:
    raise ConfigError(f"{_where(path)}: unknown key(s) {sorted(unknown)}; allowed: "
                      f"{sorted(allowed)}")


def _physical(path: str, name: str, value: float) -> float:
  constraint, unit, _ = PARAMS[name]
  if constraint == "positive" and not value > 0:
    raise ConfigError(f"{path}: {name} must be > 0 [{unit}], got {value}")
  if constraint == "nonneg" and value < 0:
    raise ConfigError(f"{path}: {name} must be >= 0 [{unit}], got {value}")
  if constraint == "unit" and not 0 <= value <= 1:
    raise ConfigError(f"{path}: {name} must be in [0, 1], got {value}")
  return value


def _parameter(path: str, name: str, task: str) -> None:
  if name not in PARAMS:
    raise ConfigError(f"{path}: unknown parameter {name!r}; parameters of task {task!r}: "
                      f"{', '.join(TASK_PARAMS[task])}")
  if name not in TASK_PARAMS[task]:
    raise ConfigError(f"{path}: parameter {name!r} does not apply to task {task!r}; "
                      f"its parameters: {', '.join(TASK_PARAMS[task])}")


def _grid_axis(path: str, name: str, spec: Any) -> Axis:
  if isinstance(spec, list):
    if not spec:
      raise ConfigError(f"{path}: empty list of values")
    values = [_physical(path, name, _number(f"{path}[{i}]", v)) for i, v in enumerate(spec)]
    return Axis(name, "values", tuple(values))
  spec = _table(path, spec)
  _no_unknown(path, spec, {"start", "stop", "num", "log", "endpoint"})
  for key in ("start", "stop", "num"):
    if key not in spec:
      raise ConfigError(f"{path}: a range needs start, stop and num (missing {key!r}); or "
                        "give a list of values")
  start, stop = _number(f"{path}.start", spec["start"]), _number(f"{path}.stop", spec["stop"])
  num = _integer(f"{path}.num", spec["num"], 1)
  log = _bool(f"{path}.log", spec.get("log", False))
  endpoint = _bool(f"{path}.endpoint", spec.get("endpoint", True))
  if num > 1 and start == stop:
    raise ConfigError(f"{path}: empty range (start == stop == {start}) with num = {num}; "
                      f"put a single value in [fixed] instead")
  if log:
    if start <= 0 or stop <= 0:
      raise ConfigError(f"{path}: a log range needs start and stop > 0, got {start}, {stop}")
    values = np.geomspace(start, stop, num, endpoint=endpoint)
  else:
    values = np.linspace(start, stop, num, endpoint=endpoint)
  for v in (start, stop):
    _physical(path, name, v)
  return Axis(name, "values", tuple(float(v) for v in values))


def _random_axis(path: str, name: str, spec: Any) -> Axis:
  if isinstance(spec, list):
    spec = {"values": spec}
  spec = _table(path, spec)
  _no_unknown(path, spec, {"low", "high", "log", "values"})
  if "values" in spec:
    if set(spec) - {"values"}:
      raise ConfigError(f"{path}: give either values (a choice) or low/high, not both")
    return _grid_axis(path, name, spec["values"])
  for key in ("low", "high"):
    if key not in spec:
      raise ConfigError(f"{path}: a random axis needs low and high (missing {key!r}), or "
                        "values = [...]")
  low, high = _number(f"{path}.low", spec["low"]), _number(f"{path}.high", spec["high"])
  log = _bool(f"{path}.log", spec.get("log", False))
  if not low < high:
    raise ConfigError(f"{path}: empty range: need low < high, got low = {low}, high = {high}")
  if log and low <= 0:
    raise ConfigError(f"{path}: a log range needs low > 0, got {low}")
  for v in (low, high):
    _physical(path, name, v)
  return Axis(name, "uniform", (), low, high, log)


def _bool(path: str, value: Any) -> bool:
  if not isinstance(value, bool):
    raise ConfigError(f"{path}: expected true or false, got {value!r}")
  return value


def _object_spec(spec: Any) -> dict:
  spec = dict(_table("object", spec))
  if "preset" in spec:
    if set(spec) != {"preset"}:
      raise ConfigError("object: give either preset = NAME or a factory spec (shape = ...), "
                        "not both")
    _choice("object.preset", spec["preset"], tuple(TABLE_I))
    return spec
  try:
    from_dict(spec)
  except ValueError as e:
    raise ConfigError(f"object: {e}") from None
  return spec


def base_object(spec: dict):
  """The concrete PlanarObject of a validated object spec."""
  return TABLE_I[spec["preset"]] if "preset" in spec else from_dict(spec)


def _plan_options(spec: Any, path: str = "plan") -> dict:
  spec = dict(_table(path, spec))
  _no_unknown(path, spec, PLAN_KEYS)
  out = dict(method=_choice(f"{path}.method", spec.get("method", "hybrid"), METHODS),
             max_pokes=_integer(f"{path}.max_pokes", spec.get("max_pokes", 4), 1),
             symmetry=_integer(f"{path}.symmetry", spec.get("symmetry", 1), 1),
             seed=_integer(f"{path}.seed", spec.get("seed", 0), 0),
             workspace=_choice(f"{path}.workspace", spec.get("workspace", "default"),
                               ("default", "none")))
  tol = spec.get("tolerance", [1e-3, 1e-2])
  if not isinstance(tol, list) or len(tol) != 2:
    raise ConfigError(f"{path}.tolerance: expected [translation m, rotation rad], got {tol!r}")
  out["tolerance"] = [_number(f"{path}.tolerance[{i}]", v) for i, v in enumerate(tol)]
  if min(out["tolerance"]) < 0:
    raise ConfigError(f"{path}.tolerance: must be >= 0, got {tol}")
  weights = spec.get("weights", [1.0, 0.1, 1e-3])
  if not isinstance(weights, list) or len(weights) != 3:
    raise ConfigError(f"{path}.weights: expected [translation, rotation, pokes], got {weights!r}")
  out["weights"] = [_number(f"{path}.weights[{i}]", v) for i, v in enumerate(weights)]
  if min(out["weights"]) < 0:
    raise ConfigError(f"{path}.weights: must be >= 0, got {weights}")
  if "max_impulse" in spec:
    out["max_impulse"] = _number(f"{path}.max_impulse", spec["max_impulse"])
    if out["max_impulse"] <= 0:
      raise ConfigError(f"{path}.max_impulse: must be > 0 [N s], got {out['max_impulse']}")
  out["cone_fraction"] = _number(f"{path}.cone_fraction", spec.get("cone_fraction", 0.95))
  if not 0 < out["cone_fraction"] <= 1:
    raise ConfigError(f"{path}.cone_fraction: must be in (0, 1], got {out['cone_fraction']}")
  budget = dict(_table(f"{path}.budget", spec.get("budget", {})))
  allowed = set(DEFAULT_BUDGETS[out["method"]])
  _no_unknown(f"{path}.budget", budget, allowed)
  for k, v in budget.items():
    budget[k] = _integer(f"{path}.budget.{k}", v, 1)
  out["budget"] = dict(DEFAULT_BUDGETS[out["method"]], **budget)
  return out


def parse_config(data: dict) -> SweepConfig:
  """Validates a config dict (as from TOML) into a `SweepConfig`.

  Raises:
    ConfigError: unknown keys, wrong types, empty ranges, NaN or infinite
      numbers, negative physical parameters, parameters that do not apply to
      the task, a "fast" model with a varying shape, too many cases.
  """
  data = _table("", data)
  _no_unknown("", data, TOP_KEYS)
  if "task" not in data:
    raise ConfigError(f"config: missing 'task' (one of {', '.join(TASKS)})")
  task = _choice("task", data["task"], TASKS)
  default_model = "fast" if task == "plan" else "coupled"
  model = _choice("model", data.get("model", default_model), MODELS)
  dtype = _choice("dtype", data.get("dtype", "float32"), DTYPES)
  if "object" not in data:
    raise ConfigError("config: missing [object] (preset = 'box1', or a factory spec with "
                      "shape = 'box' | 'cylinder' | 'prism')")
  obj_spec = _object_spec(data["object"])
  obj = base_object(obj_spec)

  design = _table("design", data.get("design", {}))
  _no_unknown("design", design, DESIGN_KEYS)
  kind = _choice("design.kind", design.get("kind", "grid"), DESIGNS)
  axes_spec = _table("design.axes", design.get("axes", {}))
  axes = []
  for name, spec in axes_spec.items():
    path = f"design.axes.{name}"
    _parameter(path, name, task)
    axes.append((_grid_axis if kind == "grid" else _random_axis)(path, name, spec))
  if kind == "random":
    if "count" not in design:
      raise ConfigError("design.count: a random design needs count (number of cases)")
    count = _integer("design.count", design["count"], 1)
    seed = _integer("design.seed", design.get("seed", 0), 0)
  else:
    for key in ("count", "seed"):
      if key in design:
        raise ConfigError(f"design.{key}: only for kind = 'random' (a grid has "
                          "prod(len(axis)) cases)")
    count, seed = 0, 0

  fixed_spec = _table("fixed", data.get("fixed", {}))
  fixed = {}
  for name, value in fixed_spec.items():
    path = f"fixed.{name}"
    _parameter(path, name, task)
    if any(a.name == name for a in axes):
      raise ConfigError(f"{path}: {name!r} is also a design axis; keep it in one place")
    fixed[name] = _physical(path, name, _number(path, value))

  given = {a.name for a in axes} | set(fixed)
  if task == "poke":
    if {"impulse", "tool_speed"} <= given:
      raise ConfigError("poke: give impulse or tool_speed, not both (the other is derived "
                        "through eq. 15 with e_r and directional_mass)")
    if not {"impulse", "tool_speed"} & given:
      raise ConfigError("poke: needs impulse [N s] or tool_speed [m/s], as an axis or in [fixed]")
  if task == "plan" and "impulse" in given:
    raise ConfigError("plan: impulse is the planner's to choose; bound it with "
                      "plan.max_impulse or tool_speed")
  for name in ("length", "width"):
    if name in given and obj.shape != "box":
      raise ConfigError(f"{name}: only for box objects (the object is a {obj.shape}); "
                        "use spread to scale the support")
  if "radius" in given and obj.shape != "cylinder":
    raise ConfigError(f"radius: only for cylinder objects (the object is a {obj.shape})")
  if {"length", "width", "radius"} & given and np.any(np.asarray(obj.com_offset) != 0):
    raise ConfigError("length/width/radius sweeps need an object with a centred CoM "
                      "(com_offset = [0, 0]): the support weights are kept, which balances "
                      "the object only about its geometric centre")
  if model == "fast":
    shape = [a.name for a in axes if a.name in SHAPE_PARAMS]
    shape += [n for n in fixed if n in SHAPE_PARAMS and not _same_shape(obj, n, fixed[n])]
    if shape:
      raise ConfigError(
          f"model 'fast' reads a SlideTable built once for the base object, but "
          f"{', '.join(shape)} change(s) its shape or support: use model = 'coupled', or "
          "sweep only mass, mu_d, mu_s and the poke (the table depends on the support and "
          "I/m, and I scales with m)")

  chunk = data.get("chunk_size", "auto")
  if chunk != "auto":
    chunk = _integer("chunk_size", chunk, 1)
  block = data.get("block_size", "auto")
  if block != "auto":
    block = _integer("block_size", block, 1)
  plan = _plan_options(data.get("plan", {})) if task == "plan" else {}
  if task != "plan" and "plan" in data:
    raise ConfigError("plan: options for task = 'plan' only")

  raw = dict(task=task, model=model, dtype=dtype, object=obj_spec,
             design=dict(kind=kind, count=count, seed=seed,
                         axes={a.name: dataclasses.asdict(a) for a in axes}),
             fixed=fixed, chunk_size=chunk, block_size=block, plan=plan)
  cfg = SweepConfig(task=task, model=model, object=obj_spec, design=kind, axes=tuple(axes),
                    count=count, seed=seed, fixed=fixed, chunk_size=1,
                    block_size=None if block == "auto" else block, dtype=dtype, plan=plan,
                    raw=raw, shape=obj.shape)
  if cfg.num_cases > MAX_CASES:
    raise ConfigError(f"design: {cfg.num_cases} cases; at most {MAX_CASES} per sweep "
                      "(split it into several sweeps)")
  if chunk == "auto":
    chunk = auto_chunk_size(cfg)
  raw["chunk_size"] = chunk
  return dataclasses.replace(cfg, chunk_size=chunk, raw=raw)


def _same_shape(obj, name: str, value: float) -> bool:
  size = np.asarray(obj.size)
  current = {"length": size[0], "width": size[1], "radius": float(obj.radius), "spread": 1.0}
  return bool(np.isclose(current[name], value, rtol=0, atol=0))


def output_columns(cfg: SweepConfig) -> dict[str, str]:
  """Output column -> kind, for cfg's task (derived impulse/tool speed included)."""
  out = {}
  if cfg.task == "poke":
    derived = "tool_speed" if "impulse" in cfg.active_params else "impulse"
    out[derived] = "float"
  out.update(OUTPUTS[cfg.task])
  return out


def columns(cfg: SweepConfig) -> dict[str, str]:
  """Every column of a result row: case, the parameters, the outputs."""
  return dict(case="int", **{p: "float" for p in cfg.params}, **output_columns(cfg))


def bytes_per_case(cfg: SweepConfig) -> int:
  """Host bytes of one output row (every column, 8 bytes each at most)."""
  return 8 * (1 + len(cfg.params) + len(output_columns(cfg)))


def auto_chunk_size(cfg: SweepConfig, budget: int = AUTO_CHUNK_BYTES) -> int:
  """Cases per chunk so that one chunk's output stays within `budget` bytes.

  A power of two (so that it divides evenly over 1, 2, 4, 8 devices and any
  power-of-two block), at most the number of cases rounded up to one; the
  planner, some thousand times slower per case than a slide, gets chunks of
  at most 4096 so that a killed sweep loses minutes, not hours.
  """
  per_case = bytes_per_case(cfg)
  chunk = 1 << max(int(math.floor(math.log2(max(budget // per_case, 1)))), 0)
  if cfg.task == "plan":
    chunk = min(chunk, 4096)
  return int(min(chunk, 1 << max(int(math.ceil(math.log2(max(cfg.num_cases, 1)))), 0)))
