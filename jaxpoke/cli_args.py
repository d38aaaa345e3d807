"""Argument checks the `jaxpoke` subcommands share; each refuses bad input in one line.

A refusal says what is wrong, which option, path or field, and what is
allowed; it raises `InputError` (exit status 2) or, inside argparse, an
ArgumentTypeError that argparse reports with the usage (also status 2).
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import os
import re
import tempfile
import zipfile

from jaxpoke.cli_status import InputError
from jaxpoke.objects import TABLE_I, PlanarObject, load_object

# Options whose value is a comma-separated vector that may start with a minus
# sign ("--twist -1,0,0"): argparse would take "-1,0,0" for an option.
VECTOR_OPTIONS = ("--twist", "--start", "--goal", "--noise")
_NUMBER_START = re.compile(r"-\.?\d")



def join_negative_vectors(argv: list[str]) -> list[str]:
  """argv with "--twist -1,0,0" written "--twist=-1,0,0", so argparse keeps the value."""
  out = []
  i = 0
  while i < len(argv):
    token = argv[i]
    if token in VECTOR_OPTIONS and i + 1 < len(argv) and _NUMBER_START.match(argv[i + 1]):
      out.append(f"{token}={argv[i + 1]}")
      i += 2
      continue
    out.append(token)
    i += 1
  return out


def parse_floats(text: str, n: int, name: str, finite: bool = True) -> list[float]:
  """`n` comma-separated numbers of option --`name`."""
  try:
    values = [float(x) for x in text.split(",")]
  except ValueError:
    raise InputError(f"--{name} must be {n} comma-separated numbers, got {text!r}") from None
  if len(values) != n:
    raise InputError(f"--{name} must be {n} comma-separated numbers, got {len(values)} "
                     f"in {text!r}")
  if finite and not all(math.isfinite(v) for v in values):
    raise InputError(f"--{name} must be finite numbers, got {text!r}")
  return values


def _checked(text: str, convert, ok, allowed: str):
  """text converted by `convert` if `ok` of it holds, else argparse's error saying `allowed`."""
  try:
    value = convert(text)
  except ValueError:
    value = None
  if value is None or not ok(value):
    raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
  return value


def pokes(text: str) -> int:
  """argparse type of a poke count (demo --pokes, plan --max-pokes, as a sweep's
  plan.max_pokes): an integer >= 1."""
  return _checked(text, int, lambda v: v >= 1, "a whole number of pokes >= 1")


def seed(text: str) -> int:
  """argparse type of a random seed: an integer >= 0."""
  return _checked(text, int, lambda v: v >= 0, "an integer >= 0")


def scale(text: str) -> float:
  """argparse type of a scale factor: a finite number > 0."""
  return _checked(text, float, lambda v: math.isfinite(v) and v > 0, "a finite number > 0")


def input_file(path: str, what: str) -> str:
  """`path` if it is a readable file; `what` names it in the refusal ("poke log")."""
  if not os.path.exists(path):
    raise InputError(f"{what} {path}: no such file")
  if os.path.isdir(path):
    raise InputError(f"{what} {path} is a directory; give the file itself")
  if not os.access(path, os.R_OK):
    raise InputError(f"{what} {path}: permission denied (cannot read it)")
  return path


def parse_object(name: str) -> PlanarObject:
  """The object of --object: a preset name or a JSON object file."""
  if name not in TABLE_I and os.path.exists(name):
    input_file(name, "object file")
    try:
      with open(name) as f:
        spec = json.load(f)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
      raise InputError(f"object file {name} is not valid JSON: {e}") from None
    if not isinstance(spec, dict):
      raise InputError(f"object file {name} holds a JSON {type(spec).__name__}; it must hold "
                       'one JSON object, e.g. {"shape": "box", "mass": 0.2, "size": [0.2, '
                       "0.15, 0.1]}")
  try:
    return load_object(name)
  except (ValueError, TypeError) as e:
    raise InputError(f"--object {name}: {e}") from None


def npz_file(path: str, what: str) -> str:
  """`path` if it is a readable file and, for .npz, a zip archive (what numpy writes)."""
  input_file(path, what)
  if path.lower().endswith(".npz") and not zipfile.is_zipfile(path):
    raise InputError(f"{what} {path} is not an .npz archive (a zip of .npy arrays, as "
                     "numpy.savez writes); give a .csv or .npz poke log")
  return path


def _writable_folder(folder: str, option: str) -> None:
  """Creates `folder` if needed and checks that a file can be written there."""
  try:
    os.makedirs(folder, exist_ok=True)
  except FileExistsError:
    raise InputError(f"{option}: {folder} exists and is not a folder") from None
  except OSError as e:
    raise InputError(f"{option}: cannot create the folder {folder}: {e.strerror}") from None
  try:
    # A probe file, not os.access: a read-only mount passes access() for root.
    with tempfile.TemporaryFile(dir=folder):
      pass
  except OSError as e:
    why = "read-only file system" if e.errno == errno.EROFS else e.strerror
    raise InputError(f"{option}: cannot write in {folder} ({why}); choose another "
                     "path") from None


def output_file(path: str, option: str) -> str:
  """`path` if a file can be written there (its folder is created); checked before the work."""
  if os.path.isdir(path):
    raise InputError(f"{option} {path} is a directory; give a file name, e.g. "
                     f"{os.path.join(path, 'plot.png')}")
  _writable_folder(os.path.dirname(os.path.abspath(path)), option)
  if os.path.exists(path) and not os.access(path, os.W_OK):
    raise InputError(f"{option}: {path} exists and is read-only; choose another path")
  return path


def output_folder(path: str, option: str) -> str:
  """`path` if it is (or can be made) a folder to write in; checked before the work."""
  if os.path.exists(path) and not os.path.isdir(path):
    raise InputError(f"{option} {path} is a file; give a folder")
  _writable_folder(path, option)
  return path
