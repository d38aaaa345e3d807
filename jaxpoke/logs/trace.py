"""`Trace`: per-poke time series (force trace, pose track), stored padded."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from jaxpoke.logs.schema import frozen_copy, log_error


@dataclasses.dataclass(frozen=True, eq=False)
class Trace:
  """Per-poke time series stored padded: row i is `samples[i, :lengths[i]]`.

  samples: (N, T, C) float, NaN past each row's length; T is the longest row.
  lengths: (N,) int, 0 where a poke has no trace.
  Channel 0 is time [s], strictly increasing within a row.
  """

  samples: np.ndarray
  lengths: np.ndarray

  def __post_init__(self):
    object.__setattr__(self, "samples", frozen_copy(np.asarray(self.samples, dtype=np.float64)))
    object.__setattr__(self, "lengths", frozen_copy(np.asarray(self.lengths, dtype=np.int64)))

  @classmethod
  def from_rows(cls, rows: Sequence[np.ndarray | None], num_channels: int) -> Trace:
    """Pad per-poke arrays of shape (T_i, num_channels) (None: no trace) into a Trace."""
    rows = [np.zeros((0, num_channels)) if row is None else np.asarray(row, float) for row in rows]
    for i, row in enumerate(rows):
      if row.ndim != 2 or row.shape[1] != num_channels:
        raise log_error(
          "trace",
          [i],
          f"row {i}: trace samples must have shape (T, {num_channels}), got {row.shape}",
        )
    lengths = np.array([len(row) for row in rows], dtype=np.int64)
    samples = np.full((len(rows), int(lengths.max(initial=0)), num_channels), np.nan)
    for i, row in enumerate(rows):
      samples[i, : len(row)] = row
    return cls(samples, lengths)

  @classmethod
  def empty(cls, num_rows: int, num_channels: int) -> Trace:
    """A trace with `num_rows` rows and no samples."""
    return cls(np.zeros((num_rows, 0, num_channels)), np.zeros(num_rows, dtype=np.int64))

  def __len__(self) -> int:
    return len(self.lengths)

  def row(self, i: int) -> np.ndarray:
    """Samples of poke i: (lengths[i], C), read-only."""
    return self.samples[i, : self.lengths[i]]

  def take(self, indices: np.ndarray) -> Trace:
    """Rows `indices` (ints), padding trimmed to the longest kept row."""
    lengths = self.lengths[indices]
    return Trace(self.samples[indices, : int(lengths.max(initial=0))], lengths)

  def equals(self, other: Trace) -> bool:
    """Same lengths and samples (NaN equals NaN; padding ignored)."""
    return (
      self.samples.shape[2:] == other.samples.shape[2:]
      and np.array_equal(self.lengths, other.lengths)
      and all(np.array_equal(self.row(i), other.row(i), equal_nan=True) for i in range(len(self)))
    )


def concatenate_traces(traces: Sequence[Trace | None], sizes: Sequence[int], num_channels: int):
  if all(trace is None for trace in traces):
    return None
  # A log without traces joins as rows of length 0, which means "no trace".
  traces = [
    Trace.empty(size, num_channels) if trace is None else trace
    for trace, size in zip(traces, sizes)
  ]
  longest = max(trace.samples.shape[1] for trace in traces)
  padded = [
    np.pad(
      trace.samples,
      ((0, 0), (0, longest - trace.samples.shape[1]), (0, 0)),
      constant_values=np.nan,
    )
    for trace in traces
  ]
  return Trace(np.concatenate(padded), np.concatenate([trace.lengths for trace in traces]))
