"""Sample grids contain 0, every boundary and the duration exactly."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from planner import InvalidInputError, plan
from planner.core.sampling import sample_times


def test_rate_that_does_not_divide_the_duration_still_ends_at_duration() -> None:
    t = sample_times(1.05, 10.0, np.array([0.0, 0.35, 0.7, 1.05]))
    assert t[0] == 0.0 and t[-1] == 1.05
    assert {0.35, 0.7} <= set(t.tolist())
    assert np.all(np.diff(t) > 0)
    # 0.0..1.0 (11 points; 7/10 rounds next to the boundary 0.7 and is replaced by it)
    # plus 0.35 and 1.05.
    assert len(t) == 11 + 2


def test_boundaries_replace_grid_points_that_round_next_to_them() -> None:
    p = plan([0, 0, 0], [1, 1, 1], 3.3)
    t = p.sample_times(100.0)
    for b in p.boundaries:
        assert b in t
    assert np.min(np.diff(t)) > 1e-6


@given(duration=st.floats(0.01, 50), rate=st.floats(0.1, 500))
def test_grid_properties(duration: float, rate: float) -> None:
    bounds = np.linspace(0, duration, 5)
    t = sample_times(duration, rate, bounds)
    assert t[0] == 0.0 and t[-1] == duration
    assert np.all(np.diff(t) > 0)
    assert set(bounds.tolist()) <= set(t.tolist())
    assert np.max(np.diff(t)) <= 1 / rate * (1 + 1e-9)


@pytest.mark.parametrize("rate", [0.0, -5.0, float("nan"), float("inf")])
def test_bad_rate_is_named(rate: float) -> None:
    with pytest.raises(InvalidInputError) as exc:
        sample_times(1.0, rate, np.array([0.0, 1.0]))
    assert exc.value.argument == "sample_rate"
