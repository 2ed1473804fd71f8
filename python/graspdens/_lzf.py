"""LZF decompression (the codec of PCL's ``DATA binary_compressed``), in numpy.

LZF stream format (liblzf, M. Lehmann), a sequence of tokens, each starting with a control
byte ``c``:

* ``c < 32``: a *literal run*: the next ``c + 1`` input bytes are copied to the output;
* ``c >= 32``: a *back reference*: ``L = c >> 5`` (1..7); when ``L == 7`` one more byte is
  added to it; then one byte ``lo``. The token copies ``L + 2`` bytes from
  ``offset = ((c & 31) << 8) + lo + 1`` bytes back in the *output*. Source and destination
  may overlap (offset < length), which encodes runs: offset 1 repeats the last byte.

LZF is sequential by construction, so the decoder works in three passes:

1. the length of the token that *would* start at every input byte is computed at once
   (vectorised), after which only the chain of actual token starts is walked in Python
   (one list lookup per token, ~0.1 µs each);
2. every output byte gets a pointer: itself for literal bytes, ``position - offset`` for
   back-referenced bytes (vectorised per token kind);
3. pointers are resolved by pointer jumping (``p <- p[p]``) restricted to the still
   unresolved bytes, so long overlapping runs cost O(log run length) passes, not a loop.
"""

from __future__ import annotations

import numpy as np

__all__ = ["lzf_decompress"]

# PCD payloads are far below 2 GiB; 32-bit indices halve the memory traffic of every pass.
_IDX = np.int32


def _segment_positions(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """All integers of the half-open segments ``[starts[k], starts[k] + lengths[k])``."""
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=_IDX)
    # Offset of every element within the concatenation, minus the concatenation offset of
    # its segment, plus the segment's start.
    seg_begin = np.cumsum(lengths, dtype=_IDX) - lengths
    return np.repeat(starts - seg_begin, lengths) + np.arange(total, dtype=_IDX)


def lzf_decompress(data: bytes | bytearray | memoryview | np.ndarray, expected_size: int) -> bytes:
    """Decompress an LZF stream to exactly ``expected_size`` bytes.

    Raises ``ValueError`` when the stream is truncated, refers before the start of the
    output, or does not decode to ``expected_size`` bytes.
    """
    if not isinstance(expected_size, (int, np.integer)) or isinstance(expected_size, bool):
        raise TypeError(f"expected_size must be an int, got {type(expected_size).__name__}")
    expected_size = int(expected_size)
    if expected_size < 0:
        raise ValueError(f"expected_size must be >= 0, got {expected_size}")
    if isinstance(data, np.ndarray):
        buf = np.ascontiguousarray(data, dtype=np.uint8).ravel()
    else:
        buf = np.frombuffer(data, dtype=np.uint8)
    n_in = buf.size
    if n_in == 0:
        if expected_size == 0:
            return b""
        raise ValueError(f"LZF: empty input but {expected_size} bytes expected")

    if n_in >= 2**31 - 300 or expected_size >= 2**31:
        raise ValueError("LZF: streams of 2 GiB or more are not supported")

    # Pass 1: token length at every input position, then walk the chain of real starts.
    c = buf.astype(_IDX)
    is_lit_at = c < 32
    ref_len_code = c >> 5
    tok_len = np.where(is_lit_at, c + 2, np.where(ref_len_code == 7, 3, 2))
    nxt = (np.arange(n_in, dtype=_IDX) + tok_len).tolist()
    starts_list = []
    append = starts_list.append
    i = 0
    while i < n_in:
        append(i)
        i = nxt[i]
    if i != n_in:
        raise ValueError(
            f"LZF: stream truncated: last token at byte {starts_list[-1]} needs {i - n_in} "
            f"byte(s) beyond the end of the {n_in}-byte input")
    starts = np.asarray(starts_list, dtype=_IDX)

    ctrl = c[starts]
    lit = ctrl < 32
    code = ctrl >> 5
    ext = (~lit) & (code == 7)
    # Output length of each token.
    out_len = np.where(lit, ctrl + 1, code + 2)
    ext_pos = starts[ext] + 1
    out_len[ext] += c[ext_pos]
    n_out = int(out_len.sum(dtype=np.int64))  # 64-bit: a corrupt stream may claim anything
    if n_out != expected_size:
        raise ValueError(
            f"LZF: stream decodes to {n_out} bytes but {expected_size} were expected")
    out_start = np.cumsum(out_len, dtype=_IDX) - out_len

    # Pass 2: pointer of every output byte, and the literal bytes themselves.
    pointer = np.empty(n_out, dtype=_IDX)
    values = np.zeros(n_out, dtype=np.uint8)
    resolved = np.zeros(n_out, dtype=bool)

    lit_out = _segment_positions(out_start[lit], out_len[lit])
    lit_in = _segment_positions(starts[lit] + 1, out_len[lit])
    values[lit_out] = buf[lit_in]
    pointer[lit_out] = lit_out
    resolved[lit_out] = True

    ref = ~lit
    lo_pos = starts[ref] + 1 + ext[ref].astype(_IDX)
    offset = ((ctrl[ref] & 31) << 8) + c[lo_pos] + 1
    ref_start = out_start[ref]
    bad = offset > ref_start
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"LZF: back reference at output byte {int(ref_start[k])} points {int(offset[k])} "
            f"bytes back, before the start of the output")
    ref_len = out_len[ref]
    ref_out = _segment_positions(ref_start, ref_len)
    # A token whose offset is shorter than its length repeats its first `offset` bytes; point
    # straight into the bytes before the token so every pointer leaves its own token.
    within = ref_out - np.repeat(ref_start, ref_len)
    off_rep = np.repeat(offset, ref_len)
    pointer[ref_out] = ref_out - within - off_rep + within % off_rep

    # Pass 3: pointer jumping over the unresolved bytes only.
    pending = ref_out
    while pending.size:
        target = pointer[pointer[pending]]
        pointer[pending] = target
        pending = pending[~resolved[target]]
    return values[pointer].tobytes()
