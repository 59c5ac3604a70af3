"""Scenarios: the room, obstacles, overhead cameras, landmarks, robots, mission and costs of one testbed.

A scenario is a TOML file (the embedded default is ``assets/scenarios/lab.toml``) read by
:func:`load_scenario` / :func:`loads_scenario` into frozen, validated objects in SI units (m, rad, s);
any problem raises :class:`ScenarioError` with one line ``"<file>: <key.path>: <problem>"``.
:func:`scenario_to_dict` and :func:`scenario_summary_text` describe a loaded scenario.

A scenario is the nominal design; its :class:`Tolerances` say how a built lab may differ, and
:func:`draw_installation` draws one such lab, an :class:`Installation` with its true scenario
(``docs/tolerances.md``).
"""

from sim.scenario.installation import Installation, draw_installation, nominal_installation
from sim.scenario.load import ScenarioError, default_scenario_path, load_scenario, loads_scenario
from sim.scenario.model import (
    LENS_MODELS,
    CameraTolerance,
    CostBand,
    CostTable,
    Landmark,
    LandmarkTolerance,
    LedLayout,
    Lens,
    Mission,
    Obstacle,
    Odometry,
    OnboardCamera,
    OverheadCamera,
    Robot,
    RobotTolerance,
    Room,
    Scenario,
    SensorEffects,
    Tolerances,
    Wall,
)
from sim.scenario.summary import scenario_summary_text, scenario_to_dict

__all__ = [
    "LENS_MODELS",
    "CameraTolerance",
    "CostBand",
    "CostTable",
    "Installation",
    "Landmark",
    "LandmarkTolerance",
    "LedLayout",
    "Lens",
    "Mission",
    "Obstacle",
    "Odometry",
    "OnboardCamera",
    "OverheadCamera",
    "Robot",
    "RobotTolerance",
    "Room",
    "Scenario",
    "ScenarioError",
    "SensorEffects",
    "Tolerances",
    "Wall",
    "default_scenario_path",
    "draw_installation",
    "load_scenario",
    "loads_scenario",
    "nominal_installation",
    "scenario_summary_text",
    "scenario_to_dict",
]
