"""Simulators that run jaxpoke's objects and robot in MuJoCo.

`jaxpoke.sim.free_object` is the ground-truth engine for a free object sliding
on a table (C MuJoCo, numpy). The closed-loop episode is `run_episode` with
its `EpisodeConfig` (jaxpoke.sim.episode, jaxpoke.sim.config), loaded on first
use: importing this package loads no simulator, so the physics core stays
free of simulator code.
"""

import importlib

_LAZY = {
  "run_episode": "jaxpoke.sim.episode",
  "EpisodeConfig": "jaxpoke.sim.config",
  "CameraConfig": "jaxpoke.sim.config",
  "PlannerConfig": "jaxpoke.sim.config",
  "LastPokeConfig": "jaxpoke.sim.config",
  "RehearsalConfig": "jaxpoke.sim.config",
  "EstimateConfig": "jaxpoke.sim.config",
  "EpisodeResult": "jaxpoke.sim.records",
  "PokeRecord": "jaxpoke.sim.records",
  "EpisodeSim": "jaxpoke.sim.episode_sim",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
  if name in _LAZY:
    return getattr(importlib.import_module(_LAZY[name]), name)
  raise AttributeError(f"module 'jaxpoke.sim' has no attribute {name!r}")
