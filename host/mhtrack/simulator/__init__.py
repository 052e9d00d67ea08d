"""The simulator: rendered multi-camera scenes with zero-error ground truth (thesis §5.1).

``scenario`` reads and validates the TOML scenario format, ``scene`` builds the room and the walking
figures, ``render`` draws them with moderngl (headless EGL), ``writer`` writes the output folder of
``mhtrack simulate`` and ``lighting`` the training images of the lighting classifier.
"""

from mhtrack.simulator.render import (LIGHTING_LABELS, FrameSet, Renderer, SimulatorError,
                                      lighting_label)
from mhtrack.simulator.scenario import Scenario, ScenarioError, load_scenario, loads_scenario

__all__ = ["LIGHTING_LABELS", "FrameSet", "Renderer", "Scenario", "ScenarioError", "SimulatorError",
           "lighting_label", "load_scenario", "loads_scenario"]
