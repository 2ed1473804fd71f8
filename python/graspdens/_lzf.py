"""LZF decompression (the codec of PCL's ``DATA binary_compressed``), pure Python.

LZF stream format (liblzf, M. Lehmann), a sequence of tokens, each starting with a control
byte ``c``:

* ``c < 32``: a *literal run*: the next ``c + 1`` input bytes are copied to the output;
* ``c >= 32``: a *back reference*: ``L = c >> 5`` (1..7); when ``L == 7`` one more byte is
  added to it; then one byte ``lo``. The token copies ``L + 2`` bytes from
  ``offset = ((c & 31) << 8) + lo + 1`` bytes back in the *output*. Source and destination
  may overlap (offset < length), which encodes runs: offset 1 repeats the last byte.

Memory. The output is one preallocated ``bytearray`` of the expected size, written in place
token by token (slice copies run at memcpy speed; an overlapping reference repeats its
period). Nothing else grows with the output, so decoding takes the output's size plus O(1).
The size is checked before allocating: no token yields more than 264 bytes from 3 input
bytes, so a stream of ``n`` bytes decodes to at most :data:`MAX_EXPANSION` ``* n`` bytes,
and a header claiming more is refused at once instead of allocating what it claims.

Time is one Python step per token (≈ 0.3–0.5 µs), i.e. linear in the input, never in
what the input claims.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MAX_EXPANSION", "lzf_decompress", "lzf_max_output"]

#: Largest output/input ratio of an LZF stream: a 3-byte long back reference yields 264 bytes.
MAX_EXPANSION = 88


def lzf_max_output(n_in: int) -> int:
    """Upper bound of the decompressed size of an ``n_in``-byte LZF stream."""
    return MAX_EXPANSION * int(n_in)


def lzf_decompress(data: bytes | bytearray | memoryview | np.ndarray, expected_size: int) -> bytearray:
    """Decompress an LZF stream to exactly ``expected_size`` bytes (a new ``bytearray``).

    Raises ``ValueError`` when ``expected_size`` exceeds what the stream could decode to,
    when the stream is truncated, refers before the start of the output, or does not decode
    to exactly ``expected_size`` bytes; ``TypeError`` when ``expected_size`` is not an int.
    """
    if not isinstance(expected_size, (int, np.integer)) or isinstance(expected_size, bool):
        raise TypeError(f"expected_size must be an int, got {type(expected_size).__name__}")
    expected_size = int(expected_size)
    if expected_size < 0:
        raise ValueError(f"expected_size must be >= 0, got {expected_size}")
    if isinstance(data, np.ndarray):
        data = np.ascontiguousarray(data, dtype=np.uint8).ravel().tobytes()
    inp = bytes(data)
    n_in = len(inp)
    if n_in == 0:
        if expected_size == 0:
            return bytearray()
        raise ValueError(f"LZF: empty input but {expected_size} bytes expected")
    if expected_size > lzf_max_output(n_in):
        raise ValueError(
            f"LZF: {expected_size} bytes expected from a {n_in}-byte stream, more than LZF can "
            f"encode ({MAX_EXPANSION} x the input at most)")

    out = bytearray(expected_size)
    i = o = 0
    while i < n_in:
        c = inp[i]
        i += 1
        if c < 32:                                   # literal run of c + 1 bytes
            length = c + 1
            if i + length > n_in:
                raise ValueError(
                    f"LZF: stream truncated: literal run at byte {i - 1} needs {length} bytes, "
                    f"{n_in - i} left in the {n_in}-byte input")
            if o + length > expected_size:
                raise _overrun(o + length, expected_size)
            out[o:o + length] = inp[i:i + length]
            i += length
            o += length
            continue
        length = c >> 5
        if length == 7:
            if i >= n_in:
                raise _truncated_reference(i - 1, n_in)
            length += inp[i]
            i += 1
        length += 2
        if i >= n_in:
            raise _truncated_reference(i - 1, n_in)
        offset = ((c & 31) << 8) + inp[i] + 1
        i += 1
        ref = o - offset
        if ref < 0:
            raise ValueError(
                f"LZF: back reference at output byte {o} points {offset} bytes back, before the "
                f"start of the output")
        if o + length > expected_size:
            raise _overrun(o + length, expected_size)
        if offset >= length:                         # source and destination disjoint
            out[o:o + length] = out[ref:ref + length]
        else:                                        # overlapping: repeats the last `offset` bytes
            period = out[ref:o]
            out[o:o + length] = (period * (length // offset + 1))[:length]
        o += length
    if o != expected_size:
        raise ValueError(f"LZF: stream decodes to {o} bytes but {expected_size} were expected")
    return out


def _overrun(reached: int, expected: int) -> ValueError:
    return ValueError(f"LZF: stream decodes to at least {reached} bytes but {expected} were expected")


def _truncated_reference(at: int, n_in: int) -> ValueError:
    return ValueError(f"LZF: stream truncated: back reference at byte {at} runs past the end of "
                      f"the {n_in}-byte input")
