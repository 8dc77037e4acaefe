"""Test-wide settings: offline, headless, and gentle on a 2-core machine."""

from __future__ import annotations

import os

# Nothing in the tests may reach a model hub; rendering is headless (EGL, Mesa llvmpipe on CI).
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
# The collection cache of a test session is its own (never the user's ~/.cache/panos); pytest-xdist
# workers of one session share it, as the benchmark's processes do.
if "PANOS_CACHE" not in os.environ:
    import tempfile

    os.environ["PANOS_CACHE"] = os.path.join(tempfile.gettempdir(), f"panos-test-cache-{os.getppid()}")

import torch  # after the environment above, which torch reads at import

torch.set_num_threads(1)
