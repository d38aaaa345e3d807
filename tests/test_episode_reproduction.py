"""The closed loop reproduces a stored reference to the digit.

tests/reproduction.py runs a fixed set of episodes (two closed-loop problems
per Table I object, an open-loop one and the demo's) and digests everything
they decide and measure; tests/data/episode_reference.json holds the digests
of the code as it was when the reference was written. A change that is meant
to leave behaviour alone must leave every digest equal; one that is meant to
change it regenerates the reference (see tests/reproduction.py) and says why.
"""

import json
import pathlib

import pytest

import reproduction

_REFERENCE = pathlib.Path(__file__).parent / "data" / "episode_reference.json"


def _reference() -> dict:
  return json.loads(_REFERENCE.read_text())


@pytest.mark.parametrize("problem", reproduction.PROBLEMS, ids=reproduction.problem_id)
def test_episode_reproduces_reference(problem):
  expected = _reference()[reproduction.problem_id(problem)]
  got = json.loads(json.dumps(reproduction.run(problem)))
  for name in sorted(set(expected) | set(got)):
    assert got.get(name) == expected.get(name), (name, got.get(name), expected.get(name))


def test_reference_covers_every_problem():
  assert set(_reference()) == {reproduction.problem_id(p) for p in reproduction.PROBLEMS}
