"""Executors keep results, failures and progress the same way, inline or in a process pool."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from panos.eval.executors import LocalExecutor, _Tally

ITEMS = [4.0, -1.0, 9.0]


@pytest.mark.parametrize("jobs", [1, 2])
def test_local_executor_keeps_results_failures_and_progress(jobs: int) -> None:
    calls: list[tuple[str, int, int]] = []
    with LocalExecutor(jobs) as ex:
        results = ex.map(math.sqrt, ITEMS, "roots", lambda *a: calls.append(a), strict=False)
    assert sorted(results) == [2.0, 3.0]
    assert ex.failures == ["-1.0: ValueError: math domain error"]
    assert calls == [("roots", k, 3) for k in range(4)]


def test_strict_map_raises_naming_the_failures_after_every_job() -> None:
    calls: list[tuple[str, int, int]] = []
    with LocalExecutor(1) as ex, pytest.raises(RuntimeError, match=r"1 of 3 roots failed:\n-1.0: ValueError"):
        ex.map(math.sqrt, ITEMS, "roots", lambda *a: calls.append(a))
    assert calls[-1] == ("roots", 3, 3) and ex.failures == []


class _TaskError(Exception):
    def __init__(self, cause: Exception) -> None:
        super().__init__("wrapped")
        self.cause = cause


def _raise_wrapped() -> None:
    raise _TaskError(KeyError("k"))


def test_tally_names_a_wrapped_failure_by_its_cause_only_when_asked() -> None:
    plain, unwrapping = _Tally("jobs", 1, None), _Tally("jobs", 1, None, unwrap=True)
    plain.take("a", _raise_wrapped)
    unwrapping.take("a", _raise_wrapped)
    assert plain.errors == ["a: _TaskError: wrapped"]
    assert unwrapping.errors == ["a: KeyError: 'k'"]


_ORPHAN_SCRIPT = """
import os, sys, time
from pathlib import Path
from panos.eval.executors import LocalExecutor

def sleeper(path):
    Path(path).write_text(str(os.getpid()))
    time.sleep(120)

if __name__ == "__main__":
    with LocalExecutor(2) as ex:
        ex.map(sleeper, [sys.argv[1] + "/a", sys.argv[1] + "/b"], "sleep", None)
"""


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie (an orphan's zombie waits for a reaper)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_pool_workers_end_when_the_evaluating_process_is_killed(tmp_path: Path) -> None:
    script = tmp_path / "evaluate.py"
    script.write_text(_ORPHAN_SCRIPT)
    parent = subprocess.Popen([sys.executable, str(script), str(tmp_path)])
    try:
        deadline = time.monotonic() + 60
        while not all((tmp_path / n).exists() for n in "ab") and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.2)  # the pid is written before the sleep starts
        workers = [int((tmp_path / n).read_text()) for n in "ab"]
        assert all(_alive(pid) for pid in workers)
    finally:
        parent.kill()  # SIGKILL: no cleanup of the pool, as when a session ends
        parent.wait()
    deadline = time.monotonic() + 10
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(pid) for pid in workers), "pool workers outlived the killed parent"
