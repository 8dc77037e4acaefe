"""What makes a recorded bag: the simulator's digest, and the content-addressed collection cache.

A teaching collection costs about an hour on two cores, so it is recorded once and found again by
content: the key of a plan's folder is the SHA-256 of the plan's bag fields and of everything that
decides what the bags contain — the code of every simulator module that recording imports (found
by importing the collector in a fresh interpreter, so a new import is never missed; its syntax
tree without docstrings, so a comment or a docstring edit keeps the bags), the message
definitions, the Go2 model and policy files, and the MuJoCo and rosbags versions. A change to any
of them gives another key, so stale bags are never found; a folder whose recorded digest differs
from the current one is refused (:func:`check_provenance`).

The cache lives outside the work tree: ``$PANOS_CACHE`` (default ``~/.cache/panos``), under
``collect/<course>-<key>/``.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

from panos.config import atomic_write_json

#: Environment variable naming the cache root.
CACHE_ENV = "PANOS_CACHE"
#: The file in a collection folder that names the simulator that recorded it.
PROVENANCE_FILE = "provenance.json"

_IMPORT_PROBE = (
    "import json, sys; import panos.sim.collect; "
    "print(json.dumps(sorted(n for n in sys.modules "
    "if n.startswith(('panos.sim', 'panos.data.msgs', 'panos.data.topics')))))"
)


class StaleCollectionError(ValueError):
    """A collection folder recorded by another simulator than the one running now."""


def cache_root() -> Path:
    """The cache root: ``$PANOS_CACHE`` or ``~/.cache/panos``."""
    env = os.environ.get(CACHE_ENV)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "panos"


def recording_modules() -> list[str]:
    """The simulator modules (and message-definition package) that recording a bag imports."""
    src = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run(
        [sys.executable, "-c", _IMPORT_PROBE], capture_output=True, text=True, check=True, env=env
    )
    return list(json.loads(out.stdout))


def code_fingerprint(source: str) -> str:
    """The source's syntax tree without docstrings, as text: comments, docstrings and layout do not
    change what a bag contains, so editing them must not make an hour of recorded bags stale."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, include_attributes=False)


def _hash_tree(h: Any, root: Path, pattern: str) -> None:
    for path in sorted(p for p in root.rglob(pattern) if p.is_file()):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())


@functools.lru_cache(maxsize=1)
def simulator_digest() -> str:
    """SHA-256 of the code, definitions, assets and versions that decide a bag's content."""
    import importlib.util

    from panos.sim.assets import go2_assets

    h = hashlib.sha256()
    for name in recording_modules():
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
            continue
        h.update(name.encode())
        h.update(code_fingerprint(Path(spec.origin).read_text()).encode())
    msgs = Path(__file__).resolve().parents[1] / "data" / "msgs"
    _hash_tree(h, msgs, "*.msg")
    assets = go2_assets()
    h.update(assets.mjcf.read_bytes())
    h.update(assets.policy.read_bytes())
    _hash_tree(h, assets.meshdir, "*")
    for dist in ("mujoco", "rosbags", "numpy", "onnxruntime"):
        h.update(f"{dist}=={metadata.version(dist)}".encode())
    return h.hexdigest()


def plan_key(bag_fields: Any) -> str:
    """The cache key of a plan: its bag fields (JSON) and the simulator digest, 16 hex digits."""
    text = json.dumps(bag_fields, sort_keys=True, default=str)
    return hashlib.sha256((text + simulator_digest()).encode()).hexdigest()[:16]


def check_provenance(folder: Path) -> None:
    """Refuse a collection folder recorded by another simulator; stamp a new one.

    Raises:
        StaleCollectionError: ``folder`` has bags recorded by another simulator digest.
    """
    path = folder / PROVENANCE_FILE
    now = simulator_digest()
    if path.exists():
        try:
            recorded = json.loads(path.read_text()).get("simulator_sha256")
        except (OSError, ValueError, AttributeError) as exc:
            raise StaleCollectionError(f"{path}: unreadable provenance ({exc})") from exc
        if recorded != now:
            raise StaleCollectionError(
                f"{folder} was recorded by another simulator (digest {str(recorded)[:12]}, now "
                f"{now[:12]}): its bags are stale; record into a new folder (or delete this one)"
            )
        return
    has_bags = any(p.suffix == ".done" for p in folder.glob("*.done")) if folder.is_dir() else False
    if has_bags:
        raise StaleCollectionError(
            f"{folder} holds bags without {PROVENANCE_FILE}: their simulator is unknown; "
            "record into a new folder (or delete this one)"
        )
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, {"simulator_sha256": now, "modules": recording_modules()})
