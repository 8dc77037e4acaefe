"""Online speed regulation: the safety guard, the caution-shaped regulator and the model controller.

``make_model_controller(run_dir, caution=...)`` builds what ``sim run --controller model:RUN_DIR``
drives; the ROS 2 (:mod:`panos.runtime.ros2`) and Spot (:mod:`panos.runtime.spot`) adapters wrap the
same controller for a robot. Importing this package loads neither torch nor the robot SDKs.
"""

from __future__ import annotations

from panos.runtime.controller import (
    ModelController,
    SensorMismatchError,
    make_model_controller,
    regulator_config,
)
from panos.runtime.regulator import Regulator, RegulatorConfig
from panos.runtime.safety import Intervention, SafetyGuard, SafetyLimits

__all__ = [
    "Intervention",
    "ModelController",
    "Regulator",
    "RegulatorConfig",
    "SafetyGuard",
    "SafetyLimits",
    "SensorMismatchError",
    "make_model_controller",
    "regulator_config",
]
