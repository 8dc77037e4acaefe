"""Online speed regulation: the safety guard, the caution-shaped regulator and the model controller.

``make_model_controller(run_dir, caution=...)`` builds what ``sim run --controller model:RUN_DIR``
drives; ``make_bundle_controller(bundle_dir)`` the same controller from an exported bundle
(:mod:`panos.runtime.bundle`), without torch; both in :mod:`panos.runtime.factory`. The ROS 2
(:mod:`panos.runtime.ros2`), Go2 (:mod:`panos.runtime.go2`) and Spot (:mod:`panos.runtime.spot`)
adapters wrap it for a robot.
Importing this package loads nothing: the names below are imported on first use, so ``panos --help``
(which imports :mod:`panos.runtime.cli`) starts without numpy or pydantic.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Public name → the module that defines it.
_EXPORTS = {
    "Intervention": "panos.runtime.safety",
    "SafetyGuard": "panos.runtime.safety",
    "SafetyLimits": "panos.runtime.safety",
    "Regulator": "panos.runtime.regulator",
    "RegulatorConfig": "panos.runtime.regulator",
    "ModelController": "panos.runtime.controller",
    "SensorMismatchError": "panos.runtime.controller",
    "make_model_controller": "panos.runtime.factory",
    "regulator_config": "panos.runtime.regulator",
    "make_bundle_controller": "panos.runtime.factory",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'panos.runtime' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this function
    return value
