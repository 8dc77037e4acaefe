"""`panos run` / `panos replay`: bad input gives one error line and exit 1; the live view binds loopback."""

from __future__ import annotations

import socket
from collections.abc import Callable
from pathlib import Path

import pytest
from tests.data.bagfactory import write_bag
from typer.testing import CliRunner

from panos.cli import app


def _err(args: list[str]) -> str:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 1, result.output
    text = result.output + (result.stderr if result.stderr_bytes is not None else "")
    assert "Traceback" not in text
    return text


def test_run_refuses_bad_options(run_factory: Callable[[str], Path], tmp_path: Path) -> None:
    run = str(run_factory("sim"))
    assert "--hostname" in _err(["run", run, "--robot", "spot"])
    assert "MCAP" in _err(["run", run, "--robot", "ros2", "--record", str(tmp_path / "x.json")])
    assert "not a trained run" in _err(["run", str(tmp_path), "--robot", "ros2"])


def test_spot_without_credentials_is_refused(
    run_factory: Callable[[str], Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("bosdyn.client")
    monkeypatch.delenv("BOSDYN_CLIENT_USERNAME", raising=False)
    monkeypatch.delenv("BOSDYN_CLIENT_PASSWORD", raising=False)
    text = _err(
        ["run", str(run_factory("spot_ros1")), "--robot", "spot", "--hostname", "127.0.0.1", "--no-view"]
    )
    assert "BOSDYN_CLIENT_USERNAME" in text


def test_replay_refuses_bad_options(tmp_path: Path) -> None:
    pytest.importorskip("cyclonedds")
    bag = tmp_path / "bag"
    write_bag(bag, "sim", 0.5)
    assert "--dds" in _err(["replay", str(bag)])
    assert "--drop" in _err(["replay", str(bag), "--dds", "--interface", "lo", "--drop", "1.5"])
    assert "--rate" in _err(["replay", str(bag), "--dds", "--interface", "lo", "--rate", "0"])
    assert "no such file" in _err(["replay", str(tmp_path / "missing.bag"), "--dds", "--interface", "lo"])


def test_live_view_serves_on_loopback() -> None:
    pytest.importorskip("foxglove")
    from panos.runtime.view import DecisionView

    view = DecisionView(None, live=True, port=0)
    try:
        assert view.port
        with socket.create_connection(("127.0.0.1", view.port), timeout=2.0):
            pass
    finally:
        view.close()
