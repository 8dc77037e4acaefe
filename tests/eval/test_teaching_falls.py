"""The teaching-falls diagnosis: edges of a layout and the metres near them."""

from __future__ import annotations

import pytest
from benchmarks.teaching_falls import internal_edges, near_edge_share


def test_edges_are_the_boundaries_between_patches_and_overlapping_windows_count_once() -> None:
    patches = [
        {"x_start": 0.0, "x_end": 3.0},
        {"x_start": 3.0, "x_end": 4.0},
        {"x_start": 4.0, "x_end": 10.0},
    ]
    assert internal_edges(patches) == [3.0, 4.0]
    # windows [2.4, 3.6] and [3.4, 4.6] overlap by 0.2 m: 2.2 m of 10
    assert near_edge_share([3.0, 4.0], 10.0, 0.6) == pytest.approx(0.22)
    # clipped at the course's ends
    assert near_edge_share([0.2], 10.0, 0.6) == pytest.approx(0.08)
    assert near_edge_share([], 10.0, 0.6) == 0.0
