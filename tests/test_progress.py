"""panos.progress: plain lines off a terminal (start, every interval, end, heartbeat), rich on one."""

from __future__ import annotations

import io
import time

import pytest

from panos.progress import Progress, choose_mode, progress


class Tty(io.StringIO):
    """A StringIO that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def test_mode_follows_the_stream_and_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PANOS_PROGRESS", raising=False)
    assert choose_mode(io.StringIO()) == "plain"
    assert choose_mode(Tty()) == "rich"
    monkeypatch.setenv("PANOS_PROGRESS", "off")
    assert choose_mode(Tty()) == "off"


def test_plain_lines_start_throttle_and_end() -> None:
    sink = io.StringIO()
    with progress("train", total=10, unit="epochs", mode="plain", interval_s=3600, stream=sink) as bar:
        for epoch in range(1, 10):
            bar.update(epoch, note=f"loss {1 / epoch:.2f}")
    lines = sink.getvalue().splitlines()
    # Start and end only: the interval (an hour) throttles the nine updates.
    assert len(lines) == 2, lines
    assert lines[0].startswith("[panos] train: 0/10 epochs (0%)") and lines[0].endswith("started")
    assert lines[1].startswith("[panos] train: 9/10 epochs (90%)") and "loss 0.11" in lines[1]
    assert lines[1].endswith("(done)")


def test_plain_lines_every_interval_and_eta() -> None:
    sink = io.StringIO()
    with progress("collect", total=4, unit="ticks", mode="plain", interval_s=0.0, stream=sink) as bar:
        for done in range(1, 5):
            bar.update(done)
    lines = sink.getvalue().splitlines()
    assert [line.split(": ", 1)[1].split(" ", 1)[0] for line in lines] == ["0/4", "1/4", "2/4", "3/4", "4/4"]
    assert "left" in lines[2] and "left" not in lines[-1]
    assert not any(line.endswith("(done)") for line in lines)  # 4/4 was already said


def test_a_resumed_count_starts_where_it_was() -> None:
    sink = io.StringIO()
    with progress(
        "train", total=10, unit="epochs", mode="plain", interval_s=0.0, stream=sink, start=8
    ) as bar:
        bar.update(9)
    lines = sink.getvalue().splitlines()
    assert lines[0].startswith("[panos] train: 8/10 epochs (80%)") and lines[0].endswith("started")
    assert "9/10" in lines[1] and "left" in lines[1]


def test_heartbeat_repeats_the_last_line_when_nothing_happens() -> None:
    sink = io.StringIO()
    with progress("ingest 2 bag(s)", mode="plain", interval_s=0.05, stream=sink):
        time.sleep(0.3)
    lines = sink.getvalue().splitlines()
    assert len(lines) >= 4, lines  # start, >= 2 heartbeats, end
    assert all(line.startswith("[panos] ingest 2 bag(s): ") and "elapsed" in line for line in lines)


def test_stages_get_their_own_lines_and_errors_say_stopped() -> None:
    sink = io.StringIO()
    with pytest.raises(RuntimeError), progress("evaluate", mode="plain", interval_s=3600, stream=sink) as bar:
        bar.stage("collect bags", 0, 3)
        bar.stage("collect bags", 3, 3)
        bar.stage("train models", 1, 2)
        raise RuntimeError("killed")
    text = sink.getvalue()
    assert "collect bags: 0/3" in text and "collect bags: 3/3 (100%)" in text
    assert "train models: 1/2 (50%)" in text and text.rstrip().endswith("(stopped)")


def test_rich_and_off_modes() -> None:
    tty = Tty()
    with progress("tokens", total=5, mode="rich", stream=tty) as bar:
        bar.update(5, 5)
        bar.log("a line")
    assert "a line" in tty.getvalue()
    silent = io.StringIO()
    with progress("train", total=3, enabled=False, stream=silent) as bar:
        bar.update(3)
    assert silent.getvalue() == ""


def test_a_closed_stream_does_not_stop_the_work() -> None:
    sink = io.StringIO()
    bar = Progress("x", 2, mode="plain", interval_s=0.0, stream=sink, heartbeat=False)
    with bar:
        sink.close()
        bar.update(1)
        bar.update(2)  # printing to the closed stream must neither raise nor lose the update
    assert bar._state["x"][:2] == (2.0, 2.0)
    assert sink.closed
