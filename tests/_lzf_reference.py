"""Test references for LZF: a greedy compressor (literals, overlapping runs, long back
references) and a byte-by-byte decoder following liblzf's definition, to check
``graspdens._lzf`` against and to build ``binary_compressed`` PCD files."""

from __future__ import annotations


def lzf_compress(data: bytes) -> bytes:
    """Greedy LZF compressor (test reference): literals, back references, long lengths."""
    out, lit, table = bytearray(), bytearray(), {}
    i, n = 0, len(data)

    def flush():
        for k in range(0, len(lit), 32):
            chunk = lit[k:k + 32]
            out.append(len(chunk) - 1)
            out.extend(chunk)
        lit.clear()

    while i < n:
        key = data[i:i + 3] if i + 3 <= n else None
        ref = table.get(key) if key else None
        if key:
            table[key] = i
        if ref is not None and i - ref <= 8192:
            length, limit = 0, min(264, n - i)
            while length < limit and data[ref + length] == data[i + length]:  # may overlap
                length += 1
            if length >= 3:
                flush()
                off, code = i - ref - 1, length - 2
                if code < 7:
                    out.append((code << 5) | (off >> 8))
                else:
                    out += bytes([(7 << 5) | (off >> 8), code - 7])
                out.append(off & 255)
                i += length
                continue
        lit.append(data[i])
        i += 1
    flush()
    return bytes(out)


def lzf_decompress_reference(inp: bytes, size: int) -> bytes:
    """Byte-by-byte decoder following liblzf's definition, to check the vectorised one."""
    out, i = bytearray(), 0
    while i < len(inp):
        c = inp[i]
        i += 1
        if c < 32:
            out += inp[i:i + c + 1]
            i += c + 1
        else:
            length = c >> 5
            if length == 7:
                length += inp[i]
                i += 1
            ref = len(out) - ((c & 31) << 8) - 1 - inp[i]
            i += 1
            for k in range(length + 2):
                out.append(out[ref + k])
    assert len(out) == size
    return bytes(out)
