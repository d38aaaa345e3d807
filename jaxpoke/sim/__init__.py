"""Simulators that run jaxpoke's objects and robot in MuJoCo.

`jaxpoke.sim.free_object` is the ground-truth engine for a free object sliding
on a table (C MuJoCo, numpy). Import submodules explicitly: this package
imports nothing on its own, so the physics core stays free of simulator code.
"""
