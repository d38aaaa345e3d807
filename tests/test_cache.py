"""jaxpoke.cache's bound on stored tables, slide_table_for keeping to it, and the tables it refuses."""

import os

import jax.numpy as jnp
import numpy as np
import pytest

from jaxpoke import TABLE_I, cache, friction


def test_keep_newest_deletes_the_least_recently_used(tmp_path):
  for age, name in enumerate(["a", "b", "c", "d", "e"]):
    path = tmp_path / f"t_{name}.npz"
    path.write_bytes(b"x")
    os.utime(path, (1000 - age, 1000 - age))  # a newest, e oldest
  (tmp_path / "other.txt").write_bytes(b"kept: not a table")
  cache.mark_used(tmp_path / "t_e.npz")  # read just now
  assert cache.keep_newest(tmp_path, "t_*.npz", 3) == 2
  assert sorted(p.name for p in tmp_path.iterdir()) == ["other.txt", "t_a.npz", "t_b.npz",
                                                        "t_e.npz"]
  assert cache.keep_newest(tmp_path / "absent", "t_*.npz", 3) == 0


def test_stored_slide_tables_are_bounded(monkeypatch, tmp_path):
  monkeypatch.setenv("JAXPOKE_CACHE_DIR", str(tmp_path))
  monkeypatch.setattr(friction, "MAX_STORED_TABLES", 2)
  monkeypatch.setattr(friction, "_TABLES", {})
  built = []

  def stand_in(obj):  # a tiny table: the bound, not the tabulation, is tested here
    built.append(float(obj.mu_d))
    return friction.SlideTable(values=jnp.zeros((2, 2, 2, 3)), cells=jnp.zeros((1, 1, 1, 24)),
                               gyration=jnp.asarray(0.05), log_sigma=jnp.asarray([-3.0, 3.0]))

  monkeypatch.setattr(friction, "build_slide_table", stand_in)
  box = TABLE_I["box1"]
  objects = [box.replace(mu_d=jnp.asarray(mu, box.mu_d.dtype)) for mu in (0.3, 0.35, 0.4)]
  for obj in objects:
    friction.slide_table_for(obj)
  stored = list((tmp_path / "slide_tables").glob("slide_table_*.npz"))
  assert len(stored) == 2 and len(built) == 3
  # A new process finds the two newest on disk and builds the oldest again.
  monkeypatch.setattr(friction, "_TABLES", {})
  for obj in objects[::-1]:
    friction.slide_table_for(obj)
  assert built == pytest.approx([0.3, 0.35, 0.4, 0.3])
  assert float(friction.slide_table_for(objects[0]).gyration) == pytest.approx(0.05)


def test_a_table_of_an_impossible_object_is_refused():
  box = TABLE_I["box1"]
  with pytest.raises(ValueError, match="mass must be a finite positive scalar"):
    friction.build_slide_table(box.replace(mass=jnp.asarray(-0.2, box.mass.dtype)))
