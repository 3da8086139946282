"""Damage to a valid file's bytes, as the fuzz tests of the readers draw it (hypothesis).

A mutation is ``(kind, argument)``: ``overwrite`` up to 8 bytes at relative positions,
``flip64`` (optional) inverts 64 bytes from a relative position, ``truncate`` cuts the file at
a relative length, ``zero`` zeroes a block of up to 4096 bytes.
"""

from __future__ import annotations

from typing import Any

from hypothesis import strategies as st


def mutations(*, flip64: bool = False) -> st.SearchStrategy[tuple[str, Any]]:
    """The mutations to draw; ``flip64`` adds the inverted 64-byte block."""
    overwrite = st.tuples(
        st.just("overwrite"),
        st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), min_size=1, max_size=8),
    )
    flipped = [st.tuples(st.just("flip64"), st.floats(0, 1))] if flip64 else []
    truncate = st.tuples(st.just("truncate"), st.floats(0, 1))
    zero = st.tuples(st.just("zero"), st.tuples(st.floats(0, 1), st.integers(1, 4096)))
    return st.one_of(overwrite, *flipped, truncate, zero)


def mutate(data: bytes, mutation: tuple[str, Any]) -> bytes:
    """``data`` with ``mutation`` applied."""
    kind, arg = mutation
    buf = bytearray(data)
    if kind == "overwrite":
        for where, byte in arg:
            buf[min(int(where * len(buf)), len(buf) - 1)] = byte
    elif kind == "flip64":
        start = min(int(arg * len(buf)), len(buf) - 64)
        buf[start : start + 64] = bytes(b ^ 0xFF for b in buf[start : start + 64])
    elif kind == "truncate":
        del buf[int(arg * len(buf)) :]
    else:
        start = int(arg[0] * len(buf))
        buf[start : start + arg[1]] = bytes(len(buf[start : start + arg[1]]))
    return bytes(buf)
