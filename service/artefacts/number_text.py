"""The JSON text of a block's numbers, all of a kind in one orjson call: the messages'
timestamps, and floats exactly as ``float.__repr__`` (and so json.dumps) writes them.
Why and how is in docs/mcap.md ("Float texts").
"""

from __future__ import annotations

import collections
import re

import numpy as np
import orjson
from numpy.typing import NDArray

from service.artefacts.channel import NS_PER_S, NSEC_PIECE


def stamp_texts(times: NDArray[np.uint64]) -> list[bytes]:
    """The text from ``timestamp.sec`` to ``nsec`` of messages at ``times`` ns (not
    empty): ``sec,"nsec":nsec``."""
    stamps = np.stack([times // NS_PER_S, times % NS_PER_S], axis=1)
    text = orjson.dumps(stamps, option=orjson.OPT_SERIALIZE_NUMPY)[2:-2]  # a],[b],[...
    return text.replace(b"],[", b" ").replace(b",", NSEC_PIECE).split(b" ")


# orjson writes each float64 with float.__repr__'s digits (both give the shortest text
# that round-trips, the nearest such when there are several) and layout, except in
# 1e-9 <= |x| < 1e-4: it writes 1e-05 <= |x| < 1e-04 positionally (0.000012 where
# Python writes 1.2e-05), and a one-digit exponent without its leading zero (1e-7 where
# Python writes 1e-07). These rewrite those forms, in a text of such values only, as
# Python writes them; the tests hold the result to float.__repr__ over every binade.
_REWRITTEN = (1e-10, 1e-4)
"""Magnitudes whose orjson text is rewritten: the above with a margin below (where
orjson's exponents have two digits, like Python's)."""
_ORJSON_SHORT_EXPONENT = re.compile(rb"e-([0-9])(?![0-9])")
_ORJSON_POSITIONAL = re.compile(rb"0\.0000([1-9])([0-9]+)")
_ORJSON_POSITIONAL_DIGIT = re.compile(rb"0\.0000([1-9])(?![0-9])")


def float_texts(values: NDArray[np.float64]) -> tuple[list[bytes], NDArray[np.uint64]]:
    """``float.__repr__`` of each of ``values`` (C order, not empty), ASCII, and the
    length of each.

    orjson writes the whole array in one call, about 20x faster than one
    ``float.__repr__`` call per value; the few values it writes otherwise are then
    rewritten together.
    """
    flat = np.ascontiguousarray(values, dtype=np.float64).ravel()
    text = orjson.dumps(flat, option=orjson.OPT_SERIALIZE_NUMPY)
    # The texts end at the commas and at the closing bracket; the first starts at 1.
    ends = np.flatnonzero(np.frombuffer(text, dtype=np.uint8) == _COMMA).astype(np.uint64)
    sizes = np.empty(flat.size, dtype=np.uint64)
    sizes[:-1] = ends
    sizes[-1] = len(text) - 1
    sizes[1:] -= ends + np.uint64(1)
    sizes[0] -= 1
    texts = text[1:-1].split(b",")
    magnitudes = np.abs(flat)
    low, high = _REWRITTEN
    odd = np.flatnonzero((magnitudes >= low) & (magnitudes < high))
    if odd.size:
        where = odd.tolist()
        rewritten = b",".join([texts[i] for i in where])
        rewritten = _ORJSON_SHORT_EXPONENT.sub(rb"e-0\1", rewritten)
        rewritten = _ORJSON_POSITIONAL.sub(rb"\1.\2e-05", rewritten)
        rewritten = _ORJSON_POSITIONAL_DIGIT.sub(rb"\1e-05", rewritten)
        fixed = rewritten.split(b",")
        collections.deque(map(texts.__setitem__, where, fixed), maxlen=0)
        sizes[odd] = byte_lengths(fixed)
    return texts, sizes


_COMMA = ord(",")


def byte_lengths(texts: list[bytes]) -> NDArray[np.uint64]:
    """The length of each of ``texts``, B."""
    return np.fromiter(map(len, texts), dtype=np.uint64, count=len(texts))
