"""Fuzzing the readers (issue 11): valid files written by our writers, mutated, must either
read to a well-formed result or fail with a documented exception — and files that mean the
same as the clean one must read to the clean data.

Seeded and derandomized (hypothesis' ``derandomize=True``): the same cases every run, a few
seconds in total. Crashes (a segfault cannot be caught in-process) and hangs are measured by
``benches/fuzz_readers.py``, which runs thousands of these cases in subprocesses with a
timeout. Case machinery (corpus, mutations, oracle): ``tests/_reader_fuzz.py``.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import _reader_fuzz as F

_DIR = Path(tempfile.mkdtemp(prefix="graspdens-fuzz-"))
atexit.register(shutil.rmtree, _DIR, ignore_errors=True)
SEEDS = F.build_corpus(_DIR)
READERS = sorted({s.reader for s in SEEDS})
FUZZ = settings(derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.differing_executors])

_fraction = st.floats(0, 1, exclude_max=True, allow_nan=False)
_op = st.one_of(
    st.tuples(st.sampled_from(["flip", "set", "insert"]), _fraction, st.integers(0, 255)),
    st.tuples(st.sampled_from(["truncate", "dup_line", "del_line"]), _fraction),
    st.tuples(st.just("count"), st.integers(0, 7), st.integers(0, len(F.HUGE_COUNTS) - 1)),
)


def _read(seed: F.Seed, data: bytes):
    """(result, None) or (None, exception) of the seed's reader on ``data``."""
    path = _DIR / f"case-{seed.name}"
    path.write_bytes(data)
    try:
        return F.reader_call(seed.reader, path), None
    except F.DOCUMENTED as exc:
        return None, exc


@pytest.mark.parametrize("seed", SEEDS, ids=[f"{s.reader}-{s.name}" for s in SEEDS])
@settings(FUZZ, max_examples=6)
@given(rnd=st.randoms(use_true_random=False))
def test_clean_and_neutral_files_read_as_written(seed, rnd):
    result, exc = _read(seed, seed.data)
    assert exc is None, exc
    F.agrees(seed, result)
    variant = F.neutral_variant(seed, rnd)
    result, exc = _read(seed, variant)
    assert exc is None, f"{seed.name}: a neutral edit was refused: {exc}"
    F.check_result(seed.reader, result)
    F.agrees(seed, result)


def _declared_points(seed: F.Seed) -> int:
    if seed.reader == "read_mesh":
        return len(seed.expect["faces"])
    return len(seed.expect["points"])


@pytest.mark.parametrize("reader", READERS)
@settings(FUZZ, max_examples=100)
@given(data=st.data())
def test_mutated_files_fail_cleanly_or_read_consistently(reader, data):
    seed = data.draw(st.sampled_from([s for s in SEEDS if s.reader == reader]), label="seed")
    ops = data.draw(st.lists(_op, min_size=1, max_size=3), label="ops")
    mutated = F.apply_ops(seed.data, ops)
    result, exc = _read(seed, mutated)
    if exc is not None:
        assert str(exc), "an error must say what is wrong"
        return
    F.check_result(reader, result)
    if mutated == seed.data:
        F.agrees(seed, result)
    truncated = all(op[0] == "truncate" for op in ops) and len(mutated) < len(seed.data)
    if truncated and F.declares_its_size(seed):
        # The header says how much data follow: a cut is an error, except in the last
        # ASCII value (a shorter number) or trailing whitespace, which keep every record.
        assert not F.is_binary(seed), f"truncated binary {seed.name} read without error"
        got = len(result.faces) if reader == "read_mesh" else len(result) + result.dropped_nan
        assert got == _declared_points(seed)


@pytest.mark.parametrize("seed", [s for s in SEEDS if F.declares_its_size(s)],
                         ids=lambda s: f"{s.reader}-{s.name}")
def test_any_change_of_a_declared_count_is_an_error(seed):
    """WIDTH/HEIGHT/POINTS/element counts set to -1, 0, 2**32, 10**12, 2**64, 7.5, ...:
    refused from the header, before anything of that size is allocated."""
    n_spans = len(F._COUNT_LINE.findall(seed.data[:4096]))
    assert n_spans >= 1
    for k in range(n_spans):
        for v in range(len(F.HUGE_COUNTS)):
            mutated = F.apply_op(seed.data, ("count", k, v))
            result, exc = _read(seed, mutated)
            if mutated == seed.data:
                assert exc is None
            else:
                assert isinstance(exc, ValueError), (seed.name, k, F.HUGE_COUNTS[v], result)


@settings(FUZZ, max_examples=15)
@given(n_lines=st.integers(0, 300), where=_fraction)
def test_pcd_comment_lines_are_unlimited(n_lines, where):
    seed = next(s for s in SEEDS if s.name == "binary.pcd")
    lines = seed.data.split(b"\n")
    at = int(where * 10)   # somewhere in the 11 header lines
    data = b"\n".join(lines[:at] + [b"# c"] * n_lines + lines[at:])
    result, exc = _read(seed, data)
    assert exc is None, exc
    F.agrees(seed, result)


@settings(FUZZ, max_examples=25)
@given(values=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=3, max_size=30))
def test_text_rows_agree_with_numpy(values):
    """Any floats written as text read back as numpy parses them; non-finite rows dropped."""
    n = len(values) // 3
    rows = np.array(values[:3 * n], dtype=np.float64).reshape(n, 3)
    seed = next(s for s in SEEDS if s.name == "a.xyz")
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in rows).encode()
    result, exc = _read(seed, text)
    keep = np.isfinite(rows).all(axis=1)
    assert exc is None, exc
    np.testing.assert_array_equal(result.points, rows[keep])
    assert result.dropped_nan == n - keep.sum()
