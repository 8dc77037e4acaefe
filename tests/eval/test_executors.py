"""Executors keep results, failures and progress the same way, inline or in a process pool."""

from __future__ import annotations

import math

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
