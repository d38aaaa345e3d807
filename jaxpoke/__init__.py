"""jaxpoke: minimal-impact pokes to place objects on planar surfaces.

The physics core (objects, friction, impact, rollout) is pure JAX: every
function runs under jit, vmap and grad, float32 by default and float64 under
`jax.config.update("jax_enable_x64", True)`.
"""

__version__ = "0.2.0"

from jaxpoke.contour import (contour_point, distance_to_contour, friction_cone_angle,
                             impulse_from_angle, on_contour)
from jaxpoke.friction import (MODELS, SlideTable, build_slide_table, friction_arm,
                              gyration_radius, slide, slide_table_for, spin_torque)
from jaxpoke.impact import (delivered_impulse, impulse_to_twist, pre_impact_speed,
                            restitution_from_speeds)
from jaxpoke.objects import (GRAVITY, TABLE_I, PlanarObject, box, cylinder, from_dict,
                             load_object, prism)
from jaxpoke.rollout import body_to_world, poke, rollout, wrap_angle, world_to_body
from jaxpoke.logs import PokeLog, load_log, save_log
from jaxpoke.identify import Identification, identify, identify_batch, online_identifier
from jaxpoke.planning import Plan, Weights, plan, plan_batch

__all__ = [
    "__version__",
    "Identification", "PokeLog", "identify", "identify_batch", "load_log", "online_identifier",
    "save_log", "Plan", "Weights", "plan", "plan_batch",
    "GRAVITY", "MODELS", "TABLE_I", "PlanarObject", "SlideTable", "body_to_world", "box",
    "build_slide_table", "contour_point", "cylinder", "delivered_impulse",
    "distance_to_contour", "friction_arm", "friction_cone_angle", "from_dict",
    "gyration_radius", "impulse_from_angle", "impulse_to_twist", "load_object", "on_contour",
    "poke", "pre_impact_speed", "prism", "restitution_from_speeds", "rollout", "slide",
    "slide_table_for", "spin_torque", "world_to_body", "wrap_angle",
]
