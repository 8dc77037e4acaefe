"""Optional extras: import a robot SDK or the live view only when used, with a message naming the extra."""

from __future__ import annotations

import importlib
from types import ModuleType


class MissingExtraError(RuntimeError):
    """An optional dependency is not installed; the message names the ``panos[...]`` extra."""


#: extra → what it installs (for the message).
EXTRAS: dict[str, str] = {
    "spot": "bosdyn-client",
    "ros2": "cyclonedds",
    "go2": "unitree-sdk2py-dimos and cyclonedds",
    "view": "foxglove-sdk and mcap",
}


def require(module: str, extra: str) -> ModuleType:
    """Import ``module`` or raise :class:`MissingExtraError` naming ``extra``.

    Args:
        module: dotted module name.
        extra: the ``panos[extra]`` that provides it.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(
            f"{module} is not installed ({exc}); install the extra: pip install 'panos[{extra}]' "
            f"({EXTRAS.get(extra, extra)})"
        ) from exc
