"""EpisodeConfig's groups: plain-dict round trip and the errors that name the field."""

import pytest

from jaxpoke.sim.config import (CameraConfig, EpisodeConfig, EstimateConfig, PlannerConfig,
                                check_config)


def test_a_config_round_trips_through_a_plain_dict():
  config = EpisodeConfig(poke_budget=2, camera=CameraConfig(rest_frames=24, noise=(0.001, 0.005)),
                         planner=PlannerConfig(weights=(1.0, 0.2, 1e-3)))
  assert EpisodeConfig.from_dict(config.to_dict()) == config
  partial = EpisodeConfig.from_dict({"camera": {"rest_frames": 24}})
  assert partial.camera.rest_frames == 24 and partial.camera.noise == CameraConfig().noise
  assert partial.planner == PlannerConfig()


@pytest.mark.parametrize("fields, match", [
  ({"rest_frames": 24}, r"unknown EpisodeConfig field 'rest_frames'"),
  ({"camera": {"frames": 24}}, r"unknown CameraConfig field\(s\) \['frames'\]"),
  ({"camera": 24}, "EpisodeConfig.camera must be a dict of CameraConfig fields"),
  ([("poke_budget", 2)], "an episode config must be a dict of fields"),
])
def test_unknown_fields_and_groups_are_named(fields, match):
  with pytest.raises(ValueError, match=match):
    EpisodeConfig.from_dict(fields)


@pytest.mark.parametrize("config, match", [
  (EpisodeConfig(camera=CameraConfig(rest_frames=0)), "camera.rest_frames must be an integer"),
  (EpisodeConfig(planner=PlannerConfig(undershoot=1.5)), "planner.undershoot must be"),
  (EpisodeConfig(planner=PlannerConfig(uncertainty_aim=-1.0)), "planner.uncertainty_aim must"),
  (EpisodeConfig(planner=PlannerConfig(uncertainty_aim=float("nan"))),
   "planner.uncertainty_aim must"),
  (EpisodeConfig(planner=PlannerConfig(uncertainty_aim=True)), "planner.uncertainty_aim must"),
  (EpisodeConfig(planner=PlannerConfig(approach=0.0)), "planner.approach must"),
  (EpisodeConfig(planner=PlannerConfig(approach=float("inf"))), "planner.approach must"),
  (EpisodeConfig(tolerance=(0.005, 0.0)), "tolerance must be two numbers > 0"),
  (EpisodeConfig(estimates=EstimateConfig(identify="yes")),
   "estimates.identify must be None, True or False"),
])
def test_check_config_names_the_field(config, match):
  with pytest.raises(ValueError, match=match):
    check_config(config)
