"""A sweep on disk: one Parquet file per chunk, a manifest per host.

Layout of an output directory::

  sweep.json              the normalised config, its fingerprint, the columns
  data/chunk-00000042.parquet   rows of chunk 42 (a pyarrow dataset directory)
  manifest/p0000.jsonl    one JSON line per chunk written by process 0
  COMPLETE                written once every chunk is on disk

A chunk file is written to a temporary name, flushed and renamed (atomic on
POSIX), so a chunk is on disk whole or not at all; a killed sweep leaves at
most a temporary file, removed on restart. The manifest line of a chunk
records its rows, size and SHA-256. A resume (`verify`) checks every chunk
file against its line: a file truncated or altered after its commit (a full
disk, a copy cut short), or a line whose file is gone, is reported and the
chunk is computed again; the damaged file is moved to damaged/, not deleted.
A chunk file that a kill left without its manifest line is verified (row
count and case range) and recorded.

Parquet through pyarrow, not zarr: one self-describing file per chunk makes
the atomic rename the whole commit protocol (a zarr chunk of every column
would be several files, with no atomic commit across them), each host writes
only its own files, and the directory is a dataset that pyarrow, pandas,
polars or DuckDB read as one table.
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import json
import os
import shutil
import socket
import time

import numpy as np

from jaxpoke.sweep.config import SweepConfig
from jaxpoke.sweep.config import columns as column_kinds

FORMAT = 1


def _pa():
  # pyarrow loads only where a sweep reads or writes its Parquet files.
  try:
    import pyarrow as pa
    import pyarrow.parquet as pq
  except ImportError:  # pragma: no cover - pyarrow is a dependency
    raise ImportError("jaxpoke.sweep writes Parquet through pyarrow: pip install pyarrow") from None
  return pa, pq


def file_sha256(path: str) -> str:
  """Hex SHA-256 of a file, read in 1 MiB blocks (chunks may be larger than memory allows)."""
  digest = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(1 << 20), b""):
      digest.update(block)
  return digest.hexdigest()


@dataclasses.dataclass(frozen=True)
class Damage:
  """A committed chunk that a resume found damaged or missing: chunk, reason, and
  where its file went (None when there was none)."""

  chunk: int
  reason: str
  moved_to: str | None = None


def _atomic_write_bytes(path: str, data: bytes) -> None:
  tmp = f"{path}.tmp-{os.getpid()}"
  with open(tmp, "wb") as f:
    f.write(data)
    f.flush()
    os.fsync(f.fileno())
  os.replace(tmp, path)


class Store:
  """The output directory of one sweep (open with `Store.open`)."""

  def __init__(self, root: str, cfg: SweepConfig, process_index: int = 0):
    self.root = str(root)
    self.cfg = cfg
    self.process_index = process_index
    self.data = os.path.join(self.root, "data")
    self.manifests = os.path.join(self.root, "manifest")
    self.damage: list[Damage] = []  # what the last verifying done_chunks() found

  @classmethod
  def open(cls, root: str, cfg: SweepConfig, process_index: int = 0,
           overwrite: bool = False) -> "Store":
    """Creates `root` for `cfg`, or reopens it if it holds the same sweep."""
    root = str(root)
    meta_path = os.path.join(root, "sweep.json")
    meta = dict(format=FORMAT, fingerprint=cfg.fingerprint(), config=cfg.raw,
                num_cases=cfg.num_cases, num_chunks=cfg.num_chunks, chunk_size=cfg.chunk_size,
                columns=column_kinds(cfg))
    if os.path.exists(meta_path):
      with open(meta_path) as f:
        old = json.load(f)
      if old.get("fingerprint") != meta["fingerprint"]:
        if not overwrite:
          raise ValueError(f"{root} holds a different sweep (config fingerprint "
                           f"{old.get('fingerprint', '?')[:12]} != {meta['fingerprint'][:12]}); "
                           "use another output directory or overwrite")
        for name in ("data", "manifest"):
          shutil.rmtree(os.path.join(root, name), ignore_errors=True)
        for name in ("COMPLETE", "sweep.json"):
          if os.path.exists(os.path.join(root, name)):
            os.remove(os.path.join(root, name))
    store = cls(root, cfg, process_index)
    os.makedirs(store.data, exist_ok=True)
    os.makedirs(store.manifests, exist_ok=True)
    if not os.path.exists(meta_path):
      _atomic_write_bytes(meta_path, json.dumps(meta, indent=1).encode())
    # Temporaries of this process's earlier (killed) runs. Other hosts' own
    # are theirs to clean: they may be writing them now.
    for tmp in glob.glob(os.path.join(store.data, f".chunk-*.p{process_index:04d}.tmp*")):
      os.remove(tmp)
    return store

  def chunk_path(self, chunk: int) -> str:
    return os.path.join(self.data, f"chunk-{chunk:08d}.parquet")

  @property
  def manifest_path(self) -> str:
    return os.path.join(self.manifests, f"p{self.process_index:04d}.jsonl")

  def manifest(self) -> dict[int, dict]:
    """Chunk -> its manifest entry, over every host's manifest."""
    entries = {}
    for path in sorted(glob.glob(os.path.join(self.manifests, "p*.jsonl"))):
      with open(path) as f:
        for line in f:
          try:
            entry = json.loads(line)
          except json.JSONDecodeError:
            continue  # a line torn by a kill: its chunk is re-verified below
          chunk = int(entry["chunk"])
          # A rebuilt chunk has a newer line than its damaged predecessor's.
          if chunk not in entries or entry.get("time", 0) >= entries[chunk].get("time", 0):
            entries[chunk] = entry
    return entries

  def _expected_rows(self, chunk: int) -> int:
    return min(self.cfg.chunk_size, self.cfg.num_cases - chunk * self.cfg.chunk_size)

  def done_chunks(self, verify: bool = True) -> set[int]:
    """Chunks committed whole; records unrecorded ones (see the module docstring).

    verify: check each recorded file's size and SHA-256 against its manifest
    line (reads every file); damaged or missing chunks go to `self.damage`.
    False: trust what is recorded (a cheap listing, for the end of a run)."""
    _, pq = _pa()
    entries = self.manifest()
    files = {}
    for path in glob.glob(os.path.join(self.data, "chunk-*.parquet")):
      chunk = int(os.path.basename(path)[6:14])
      if chunk < self.cfg.num_chunks:
        files[chunk] = path
    done = set()
    if verify:
      self.damage = [Damage(c, "in the manifest, but its file is missing")
                     for c in sorted(set(entries) - set(files)) if c < self.cfg.num_chunks]
    for chunk, path in sorted(files.items()):
      entry = entries.get(chunk)
      if entry is None:
        try:
          meta = pq.read_metadata(path)
        except Exception:  # noqa: BLE001 - not a whole Parquet file: recompute it
          os.remove(path)
          continue
        if meta.num_rows != self._expected_rows(chunk):
          os.remove(path)
          continue
        self._record(chunk, meta.num_rows, os.path.getsize(path), sha256=file_sha256(path),
                     recovered=True)
      elif verify:
        reason = self._damage(path, entry)
        if reason:
          self.damage.append(Damage(chunk, reason, self._set_aside(path)))
          continue
      done.add(chunk)
    return done

  def _damage(self, path: str, entry: dict) -> str:
    """'' if the file is the one its manifest line records, else what differs."""
    size = os.path.getsize(path)
    if size != entry.get("bytes", size):
      return f"{size} bytes on disk, {entry['bytes']} when committed (truncated or altered)"
    if "sha256" in entry and file_sha256(path) != entry["sha256"]:
      return "its SHA-256 differs from the one committed (the file was altered)"
    return ""

  def _set_aside(self, path: str) -> str:
    """Moves a damaged chunk file to damaged/ (kept for inspection, out of the dataset)."""
    folder = os.path.join(self.root, "damaged")
    os.makedirs(folder, exist_ok=True)
    target = os.path.join(folder, f"{os.path.basename(path)}.{int(time.time())}")
    os.replace(path, target)
    complete = os.path.join(self.root, "COMPLETE")
    if os.path.exists(complete):
      os.remove(complete)
    return target

  def _record(self, chunk: int, rows: int, size: int, **extra) -> None:
    entry = dict(chunk=chunk, rows=rows, bytes=size, host=socket.gethostname(),
                 process=self.process_index, time=time.time(), **extra)
    with open(self.manifest_path, "a") as f:
      f.write(json.dumps(entry) + "\n")
      f.flush()
      os.fsync(f.fileno())

  def write_chunk(self, chunk: int, table: dict[str, np.ndarray], devices: int = 1) -> None:
    """Writes one chunk's columns atomically and records it in the manifest."""
    pa, pq = _pa()
    n = self._expected_rows(chunk)
    case = table["case"]
    first = chunk * self.cfg.chunk_size
    if len(case) != n or case[0] != first or case[-1] != first + n - 1:
      raise AssertionError(f"chunk {chunk}: rows {len(case)} cases {case[:1]}..{case[-1:]}, "
                           f"expected {n} from {first}")
    arrow = pa.table({k: pa.array(v) for k, v in table.items()})
    path = self.chunk_path(chunk)
    tmp = os.path.join(self.data, f".chunk-{chunk:08d}.p{self.process_index:04d}.tmp{os.getpid()}")
    try:
      pq.write_table(arrow, tmp, compression="zstd")
      with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
      digest = file_sha256(tmp)
      os.replace(tmp, path)
    except BaseException:
      # Interrupted or failed (Ctrl-C, a full disk): no half chunk stays behind.
      if os.path.exists(tmp):
        os.remove(tmp)
      raise
    self._record(chunk, n, os.path.getsize(path), sha256=digest, devices=devices)

  def mark_complete(self) -> None:
    _atomic_write_bytes(os.path.join(self.root, "COMPLETE"), b"")


def read_results(out: str, columns: list[str] | None = None, as_numpy: bool = True):
  """Every row of the sweep in `out`, sorted by case.

  Returns a dict of numpy columns (or a pyarrow Table with as_numpy=False).
  Only whole chunks are read: an unfinished sweep gives the rows so far.
  """
  pa, pq = _pa()
  files = sorted(glob.glob(os.path.join(str(out), "data", "chunk-*.parquet")))
  if not files:
    raise ValueError(f"{out}: no chunk files under data/")
  table = pa.concat_tables([pq.read_table(f, columns=columns) for f in files])
  if columns is None or "case" in columns:
    table = table.sort_by("case")
  if not as_numpy:
    return table
  return {name: table.column(name).to_numpy() for name in table.column_names}


def read_meta(out: str) -> dict:
  """The sweep.json of an output directory."""
  with open(os.path.join(str(out), "sweep.json")) as f:
    return json.load(f)
