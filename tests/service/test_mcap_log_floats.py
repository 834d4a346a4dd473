"""The MCAP log writes floats with orjson, rewritten where orjson's layout differs: the
text must be exactly ``float.__repr__``'s (what json.dumps writes), for every float."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.artefacts.number_text import float_texts as _float_texts


def assert_reprs(values: np.ndarray) -> None:
    flat = np.ascontiguousarray(values, dtype=np.float64).ravel()
    texts, sizes = _float_texts(flat)
    expected = [repr(value).encode() for value in flat.tolist()]
    mismatches = [(t, e) for t, e in zip(texts, expected, strict=True) if t != e]
    assert not mismatches, mismatches[:10]
    assert sizes.tolist() == [len(text) for text in expected]


def test_every_binade_and_sign() -> None:
    rng = np.random.default_rng(0)
    n = 200_000
    exponents = rng.integers(0, 2047, n).astype(np.uint64)  # 2047: inf and NaN, not JSON
    mantissas = rng.integers(0, 2**52, n, dtype=np.uint64)
    signs = rng.integers(0, 2, n).astype(np.uint64) << np.uint64(63)
    assert_reprs((signs | (exponents << np.uint64(52)) | mantissas).view(np.float64))


def test_powers_of_ten_and_two_and_their_neighbours() -> None:
    powers = np.concatenate([10.0 ** np.arange(-323, 309), 2.0 ** np.arange(-1074, 1024)])
    around = np.concatenate([powers, np.nextafter(powers, 0.0), np.nextafter(powers, np.inf)])
    assert_reprs(np.concatenate([around, -around]))


def test_short_decimals_and_their_neighbours() -> None:
    rng = np.random.default_rng(1)
    n = 100_000
    short = rng.integers(1, 10**6, n) * 10.0 ** rng.integers(-320, 300, n)
    assert_reprs(np.concatenate([short, np.nextafter(short, 0.0), np.nextafter(short, np.inf)]))


@pytest.mark.parametrize(
    "value",
    [
        0.0,
        -0.0,
        5e-324,
        -5e-324,
        2.2250738585072014e-308,
        1e-10,
        9.999999999999999e-11,
        1e-9,
        9.999999999999999e-10,
        1.5e-7,
        1e-5,
        -1.2e-5,
        9.999999999999999e-5,
        1e-4,
        0.1,
        1.0,
        2.0**53 + 2.0,
        9999999999999998.0,
        1e16,
        -1.7976931348623157e308,
    ],
)
def test_edges_of_the_rewritten_range(value: float) -> None:
    assert_reprs(np.array([value, 1.0, value]))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=64))
def test_any_finite_floats(values: list[float]) -> None:
    assert_reprs(np.array(values))


def test_a_plans_residuals() -> None:
    # Plans carry tiny residuals (1e-17 to 1e-5) beside ordinary values.
    rng = np.random.default_rng(2)
    values = rng.standard_normal(100_000) * 10.0 ** rng.integers(-18, 4, 100_000)
    assert_reprs(values)
