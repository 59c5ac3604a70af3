"""Scenarios: the room, obstacles, overhead cameras, landmarks, robots, mission and costs of one testbed.

A scenario is a TOML file (the embedded default is ``assets/scenarios/lab.toml``) read by
:func:`load_scenario` / :func:`loads_scenario` into frozen, validated objects in SI units (m, rad, s);
any problem raises :class:`ScenarioError` with one line ``"<file>: <key.path>: <problem>"``.
:func:`scenario_to_dict` and :func:`scenario_summary_text` describe a loaded scenario.
"""

from sim.scenario.load import ScenarioError, default_scenario_path, load_scenario, loads_scenario
from sim.scenario.model import (
    LENS_MODELS,
    CostBand,
    CostTable,
    Landmark,
    LedLayout,
    Lens,
    Mission,
    Obstacle,
    Odometry,
    OnboardCamera,
    OverheadCamera,
    Robot,
    Room,
    Scenario,
    SensorEffects,
    Wall,
)
from sim.scenario.summary import scenario_summary_text, scenario_to_dict

__all__ = [
    "LENS_MODELS",
    "CostBand",
    "CostTable",
    "Landmark",
    "LedLayout",
    "Lens",
    "Mission",
    "Obstacle",
    "Odometry",
    "OnboardCamera",
    "OverheadCamera",
    "Robot",
    "Room",
    "Scenario",
    "ScenarioError",
    "SensorEffects",
    "Wall",
    "default_scenario_path",
    "load_scenario",
    "loads_scenario",
    "scenario_summary_text",
    "scenario_to_dict",
]
