"""``panos metrics compare`` on the paper's Table I."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from panos.cli import app
from panos.metrics.compare import OUTPUT_KEYS, CompareError, compare, read_table

# Table I of the paper (mean jerk per IMU, m/s³, and vibration cost, cm); payload 15 lb = 6.8 kg.
TABLE_I = """method,payload_kg,FR,FL,HR,HL,HC,vibration_cost_cm
Spot's Inbuilt,0,240.01,792.87,354.63,739.26,546.95,0.93
VAPOR,0,255.22,667.44,333.5,653.49,449.94,0.95
VERN,0,262.34,645.66,304.93,584.39,394.59,1.1
PANOS,0,221.17,227.32,208.93,440.45,386.44,0.93
Spot's Inbuilt,6.8,341.54,779.88,925.05,599.65,836.44,3.49
VAPOR,6.8,283.94,648.49,773.94,449.55,749.40,4.04
VERN,6.8,302.39,449.10,610.45,503.30,798.39,3.77
PANOS,6.8,195.20,249.67,315.80,207.01,365.17,3.26
"""

runner = CliRunner()


def _by(results: list[dict], baseline: str, payload: float) -> dict:
    return next(r for r in results if r["baseline"] == baseline and r["payload_kg"] == payload)


def test_paper_figures() -> None:
    res = compare(read_table(TABLE_I), "PANOS")
    assert len(res) == 6 and all(tuple(r) == OUTPUT_KEYS for r in res)
    assert round(_by(res, "Spot's Inbuilt", 0)["jerk_improvement"], 3) == 0.445
    assert round(_by(res, "Spot's Inbuilt", 6.8)["jerk_improvement"], 3) == 0.617
    assert round(_by(res, "VAPOR", 6.8)["jerk_improvement"], 3) == 0.541
    assert round(_by(res, "VERN", 6.8)["jerk_improvement"], 3) == 0.500
    assert round(_by(res, "VAPOR", 6.8)["vibration_improvement"], 3) == 0.193
    assert _by(res, "Spot's Inbuilt", 0)["vibration_improvement"] == pytest.approx(0.0)


def test_cli_json_and_table(tmp_path: Path) -> None:
    path = tmp_path / "table.csv"
    path.write_text(TABLE_I)
    result = runner.invoke(app, ["metrics", "compare", str(path), "--method", "PANOS", "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.output)
    assert [sorted(r) for r in rows] == [sorted(OUTPUT_KEYS)] * 6
    assert round(_by(rows, "VERN", 6.8)["jerk_improvement"], 3) == 0.5
    human = runner.invoke(app, ["metrics", "compare", str(path), "--method", "PANOS"])
    assert human.exit_code == 0 and "61.7%" in human.output and "VAPOR" in human.output


def test_errors(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text(TABLE_I)
    result = runner.invoke(app, ["metrics", "compare", str(path), "--method", "NOPE"])
    assert result.exit_code == 1 and "NOPE" in result.output and "VAPOR" in result.output
    path.write_text("method,payload_kg,FR,FL\nA,0,1,2\n")
    result = runner.invoke(app, ["metrics", "compare", str(path), "--method", "A"])
    assert result.exit_code == 1 and "HR" in result.output and "vibration_cost_cm" in result.output
    with pytest.raises(CompareError, match="not a number"):
        read_table(TABLE_I.replace("221.17", "abc"))
    result = runner.invoke(app, ["metrics", "compare", str(tmp_path / "none.csv"), "--method", "A"])
    assert result.exit_code == 1 and "none.csv" in result.output


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("221.17", "nan", "finite"),
        ("221.17", "", "empty"),
        ("221.17", "-221.17", "negative"),
        ("0.93\nVAPOR", "inf\nVAPOR", "finite"),
    ],
)
def test_bad_cells_are_refused_with_line_and_column(old: str, new: str, message: str) -> None:
    with pytest.raises(CompareError, match=message) as info:
        read_table(TABLE_I.replace(old, new, 1))
    assert "line" in str(info.value)


def test_trials_of_one_method_and_payload_are_averaged_with_their_spread() -> None:
    text = TABLE_I + "PANOS,0,221.17,227.32,208.93,440.45,386.44,0.93\n".replace("221.17", "321.17")
    res = compare(read_table(text), "PANOS")
    row = _by(res, "Spot's Inbuilt", 0)
    assert row["method_trials"] == 2 and row["baseline_trials"] == 1
    assert row["method_jerk_std"] == pytest.approx(100 / 5 / 2**0.5)  # the two trials' means differ by 20
    assert row["method_jerk_mean"] == pytest.approx((296.862 + 316.862) / 2)


def test_duplicate_bag_rows_are_refused() -> None:
    text = (
        "method,payload_kg,jerk_mean,vibration_cost_cm,bag\nA,0,1,1,x.bag\nB,0,2,1,x.bag\nA,0,1.5,1,x.bag\n"
    )
    with pytest.raises(CompareError, match="line 4 repeats line 2"):
        read_table(text)
    rows = read_table(text.rsplit("A,0,1.5", 1)[0])
    assert compare(rows, "A")[0]["jerk_improvement"] == pytest.approx(0.5)
