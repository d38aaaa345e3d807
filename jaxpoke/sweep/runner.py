"""Evaluating chunks of cases sharded over the local devices, and the sweep loop.

A chunk of `chunk_size` cases runs as steps of `block_size` consecutive
cases per device: a `vmap` of `case_outputs` inside `jax.shard_map` over a
1-D mesh ("cases") of the local devices. The compiled step is the same
SPMD program on every device whatever their number, so the rows on 2, 3, 4
(or N) devices are the same bit for bit; only the number of steps per chunk
changes. One device is the exception XLA makes: it compiles a single-device
program without the SPMD partitioner, and the coupled integrator's rows move
by a few ulps (within rtol 1e-5, atol 1e-6 m or rad; measured 5e-7
relative). Both are checked in tests/test_sweep.py. Hosts do not talk to
each other: host h of P runs the chunks c = h (mod P) that are not on disk
yet, on its own devices.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from jaxpoke.sweep.config import SweepConfig
from jaxpoke.sweep.distributed import init_distributed  # noqa: F401  (re-export)
from jaxpoke.sweep.store import Store
from jaxpoke.sweep.tasks import case_outputs, constants

log = logging.getLogger("jaxpoke.sweep")
AXIS = "cases"
# Cases per device per step ("block_size" = "auto"): on a CPU a block's
# working set stays in cache (the coupled integrator's state is 7 x P floats
# a case) and the planner's population fits. A GPU wants wide blocks: each
# step is one dispatch (tens of microseconds of host time), so a step of a
# closed-form model must hold some 1e5 cases to keep the GPU busy; the
# coupled model's per-stage temporaries are then B x P floats (4 MB for 2^18
# cases and 4 support points).
AUTO_BLOCK = {"cpu": {"slide": 512, "poke": 512, "plan": 16},
              "gpu": {"slide": 1 << 18, "poke": 1 << 18, "plan": 1024}}


def block_size_for(cfg: SweepConfig, backend: str | None = None) -> int:
  """The block size of `cfg` on `backend` (the default backend if None)."""
  if cfg.block_size is not None:
    return cfg.block_size
  backend = backend or jax.default_backend()
  return AUTO_BLOCK["cpu" if backend == "cpu" else "gpu"][cfg.task]


class Evaluator:
  """Evaluates chunks of a sweep on a 1-D mesh of local devices.

  The compiled program is one step: `block` cases on each device (a vmap of
  `case_outputs` inside `jax.shard_map`). A chunk is a host loop of steps,
  dispatched asynchronously. Each device thus runs the same program, on the
  same shapes, whatever the number of devices: that is what makes the rows
  the same bit for bit on any N >= 2 devices (a first version, a `lax.map`
  over N-dependent blocks per device, was not: its rows moved by an ulp).

  Args:
    cfg: the sweep.
    devices: devices of the mesh (default: every local device).
  """

  def __init__(self, cfg: SweepConfig, devices: Sequence | None = None):
    if cfg.dtype == "float64" and not jax.config.jax_enable_x64:
      raise ValueError("dtype = 'float64' needs JAX_ENABLE_X64=1 set before JAX starts")
    self.cfg = cfg
    self.devices = list(devices if devices is not None else jax.local_devices())
    self.mesh = jax.make_mesh((len(self.devices),), (AXIS,), devices=self.devices)
    self.block = block_size_for(cfg, self.devices[0].platform)
    self.step = self.block * len(self.devices)
    self.consts = jax.device_put(constants(cfg),
                                 jax.sharding.NamedSharding(self.mesh, P()))
    self._fn = jax.jit(self._step)
    self._compiled = None
    self.compile_seconds = None

  def _step(self, start, consts):
    cfg, block = self.cfg, self.block
    last = cfg.num_cases - 1

    def local(start, consts):
      first = start + jax.lax.axis_index(AXIS) * block
      index = jnp.minimum(first + jnp.arange(block, dtype=jnp.int32), last)
      # Padding past the last case repeats it; the host drops those rows.
      return jax.vmap(lambda i: case_outputs(cfg, consts, i))(index)

    return jax.shard_map(local, mesh=self.mesh, in_specs=(P(), P()), out_specs=P(AXIS),
                         check_vma=False)(start, consts)

  def compile(self) -> float:
    """Compiles the step program (once); returns the seconds it took."""
    if self._compiled is None:
      begin = time.perf_counter()
      start = jnp.zeros((), jnp.int32)
      self._compiled = self._fn.lower(start, self.consts).compile()
      self.compile_seconds = time.perf_counter() - begin
    return self.compile_seconds

  def rows(self, chunk: int) -> int:
    return min(self.cfg.chunk_size, self.cfg.num_cases - chunk * self.cfg.chunk_size)

  def dispatch(self, chunk: int) -> list:
    """Starts every step of chunk `chunk` on the devices (asynchronous)."""
    self.compile()
    first = chunk * self.cfg.chunk_size
    return [self._compiled(jnp.asarray(first + s, jnp.int32), self.consts)
            for s in range(0, self.rows(chunk), self.step)]

  def fetch(self, chunk: int, steps: list) -> dict[str, np.ndarray]:
    """Host numpy columns of a dispatched chunk, padding dropped."""
    n = self.rows(chunk)
    host = jax.device_get(steps)
    out = {k: np.concatenate([h[k] for h in host])[:n] for k in host[0]}
    out["case"] = out["case"].astype(np.int64)
    return out

  def evaluate(self, chunk: int) -> dict[str, np.ndarray]:
    """Columns of chunk `chunk` (blocking)."""
    return self.fetch(chunk, self.dispatch(chunk))


def evaluate(cfg: SweepConfig, chunks: Sequence[int] | None = None,
             devices: Sequence | None = None) -> dict[str, np.ndarray]:
  """Columns of `chunks` (default all) in memory, without touching the disk."""
  ev = Evaluator(cfg, devices)
  chunks = range(cfg.num_chunks) if chunks is None else chunks
  parts = [ev.evaluate(c) for c in chunks]
  return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


@dataclasses.dataclass
class ChunkDone:
  """What the progress callback gets after each chunk written.

  chunk: its index; done/total: chunks of this run written so far / to write;
  rows: its rows; seconds: since the run started (compile included);
  compile_seconds: the compile time; rate: cases per second over the run's
  chunks, compile excluded.
  """

  chunk: int
  done: int
  total: int
  rows: int
  seconds: float
  compile_seconds: float
  rate: float


@dataclasses.dataclass
class SweepStatus:
  """Where a sweep stands after `run_sweep` returns.

  complete: every chunk is on disk (written by any host); written: chunks
  this call wrote; skipped: chunks found on disk and not recomputed;
  remaining: chunks neither done nor assigned to this call;
  compile_seconds, run_seconds, rows_written, cases_per_second (compile
  excluded); devices, process_index, process_count; damaged: committed
  chunks this call found damaged or missing on disk, as dicts (chunk,
  reason, moved_to: where the damaged file went, or None); those assigned
  to this process were computed again unless max_chunks / max_rows stopped it.
  """

  out: str
  complete: bool
  written: list
  skipped: int
  remaining: int
  compile_seconds: float
  run_seconds: float
  rows_written: int
  cases_per_second: float
  devices: int
  process_index: int
  process_count: int
  damaged: list = dataclasses.field(default_factory=list)


def run_sweep(cfg: SweepConfig, out: str, devices: Sequence | None = None,
              max_chunks: int | None = None, max_rows: int | None = None,
              progress: Callable[[ChunkDone], None] | None = None,
              process_index: int | None = None, process_count: int | None = None,
              overwrite: bool = False) -> SweepStatus:
  """Runs (or resumes) a sweep into directory `out`.

  Chunks already on disk are verified against their manifest lines (size
  and SHA-256; `store`) and skipped; damaged or missing ones are computed
  again. The others assigned to this process
  (c = process_index mod process_count) are computed and written, each
  atomically, and recorded in this process's manifest. Only one chunk is
  in flight on the devices and one on the host at a time, so memory is
  bounded by about two chunks whatever the sweep's size.

  Args:
    cfg: the sweep.
    out: output directory (created; must hold the same sweep if it exists).
    devices: local devices to shard over (default all).
    max_chunks, max_rows: stop after this many chunks or rows in this call
      (resume later by calling again).
    progress: called after each chunk written, with a `ChunkDone`.
    process_index, process_count: this host's share (default
      jax.process_index() / jax.process_count(), see `init_distributed`).
    overwrite: delete a different sweep found in `out` instead of refusing.
  """
  pi = jax.process_index() if process_index is None else process_index
  pc = jax.process_count() if process_count is None else process_count
  if not 0 <= pi < pc:
    raise ValueError(f"process_index must be in [0, {pc}), got {pi}")
  store = Store.open(out, cfg, process_index=pi, overwrite=overwrite)
  done = store.done_chunks()
  for d in store.damage:
    mine = d.chunk % pc == pi
    where = f"; the file is now {d.moved_to}" if d.moved_to else ""
    log.warning(f"chunk {d.chunk}: {d.reason}{where}; "
                + ("computing it again" if mine else f"left to process {d.chunk % pc}"))
  todo = [c for c in range(pi, cfg.num_chunks, pc) if c not in done]
  if max_chunks is not None:
    todo = todo[:max(max_chunks, 0)]
  if max_rows is not None:
    keep, rows = [], 0
    for c in todo:
      n = min(cfg.chunk_size, cfg.num_cases - c * cfg.chunk_size)
      if rows + n > max_rows:
        break
      keep.append(c)
      rows += n
    todo = keep
  begin = time.perf_counter()
  ev = Evaluator(cfg, devices) if todo else None
  compile_s = ev.compile() if ev else 0.0
  run_begin = time.perf_counter()
  written, rows_written = [], 0
  pending = None
  # One chunk computes on the devices while the previous one is written.
  for c in todo + [None]:
    future = ev.dispatch(c) if c is not None else None
    if pending is not None:
      pc_chunk, cols = pending
      table = ev.fetch(pc_chunk, cols)
      store.write_chunk(pc_chunk, table, devices=len(ev.devices))
      written.append(pc_chunk)
      rows_written += len(table["case"])
      if progress is not None:
        elapsed = time.perf_counter() - run_begin
        progress(ChunkDone(pc_chunk, len(written), len(todo), len(table["case"]),
                           time.perf_counter() - begin, compile_s,
                           rows_written / max(elapsed, 1e-9)))
    pending = (c, future) if c is not None else None
  run_s = time.perf_counter() - run_begin
  # Every file was verified above or written by this call: a listing will do.
  done = store.done_chunks(verify=False)
  complete = len(done) == cfg.num_chunks
  if complete:
    store.mark_complete()
  assigned = {c for c in range(pi, cfg.num_chunks, pc)}
  return SweepStatus(out=str(out), complete=complete, written=written,
                     skipped=len(assigned & (done - set(written))),
                     remaining=cfg.num_chunks - len(done), compile_seconds=compile_s,
                     run_seconds=run_s, rows_written=rows_written,
                     cases_per_second=rows_written / run_s if written else 0.0,
                     devices=len(ev.devices) if ev else 0, process_index=pi,
                     process_count=pc, damaged=[dataclasses.asdict(d) for d in store.damage])
