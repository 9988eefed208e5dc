"""Reading a msgpack map without decoding it: its pair count and its keys, repeats kept.

What `protocol.codec` needs beyond msgspec to hold each key of a message exactly once: the
pair count of the top-level map (read from its header on every decode) and, for the error
message of a map that fails that count, its keys in order. The payload has been parsed by
msgspec before `skip` or `top_level_keys` runs, so it is well-formed msgpack.
"""

from __future__ import annotations

from typing import Any, Final

import msgspec

_UNTYPED: Final = msgspec.msgpack.Decoder().decode

_SIZED: Final[dict[int, tuple[int, int]]] = {
    # type byte: (bytes of the length that follows, bytes after the length before the data)
    0xC4: (1, 0), 0xC5: (2, 0), 0xC6: (4, 0),  # bin 8/16/32
    0xC7: (1, 1), 0xC8: (2, 1), 0xC9: (4, 1),  # ext 8/16/32 (one type byte)
    0xD9: (1, 0), 0xDA: (2, 0), 0xDB: (4, 0),  # str 8/16/32
}  # fmt: skip
_FIXED: Final[dict[int, int]] = {
    0xC0: 1, 0xC2: 1, 0xC3: 1,  # nil, false, true
    0xCA: 5, 0xCB: 9,  # float 32/64
    0xCC: 2, 0xCD: 3, 0xCE: 5, 0xCF: 9, 0xD0: 2, 0xD1: 3, 0xD2: 5, 0xD3: 9,  # (u)int 8..64
    0xD4: 3, 0xD5: 4, 0xD6: 6, 0xD7: 10, 0xD8: 18,  # fixext 1..16
}  # fmt: skip
_CONTAINERS: Final[dict[int, tuple[int, int]]] = {
    # type byte: (bytes of the item count, objects per item)
    0xDC: (2, 1), 0xDD: (4, 1), 0xDE: (2, 2), 0xDF: (4, 2),  # array 16/32, map 16/32
}  # fmt: skip


def map_len(data: bytes) -> int:
    """The pair count in the header of the msgpack map `data`."""
    first = data[0]
    if 0x80 <= first <= 0x8F:
        return first & 0x0F
    width = 2 if first == 0xDE else 4
    return int.from_bytes(data[1 : 1 + width], "big")


def skip(data: bytes, pos: int) -> int:
    """The offset just past the msgpack object that starts at `pos` (iterative: no recursion)."""
    pending = 1
    while pending:
        pending -= 1
        first = data[pos]
        if first <= 0x7F or first >= 0xE0:  # positive / negative fixint
            pos += 1
        elif first <= 0x8F:  # fixmap
            pending += 2 * (first & 0x0F)
            pos += 1
        elif first <= 0x9F:  # fixarray
            pending += first & 0x0F
            pos += 1
        elif first <= 0xBF:  # fixstr
            pos += 1 + (first & 0x1F)
        elif first in _FIXED:
            pos += _FIXED[first]
        elif first in _SIZED:
            width, extra = _SIZED[first]
            pos += 1 + width + extra + int.from_bytes(data[pos + 1 : pos + 1 + width], "big")
        else:
            width, per_item = _CONTAINERS[first]  # KeyError: 0xC1, never valid
            pending += per_item * int.from_bytes(data[pos + 1 : pos + 1 + width], "big")
            pos += 1 + width
    return pos


def top_level_keys(data: bytes) -> list[Any]:
    """The keys of the msgpack map `data`, in order, repeats kept."""
    first = data[0]
    pos = 1 if first <= 0x8F else 3 if first == 0xDE else 5
    keys = []
    for _ in range(map_len(data)):
        end = skip(data, pos)
        keys.append(_UNTYPED(data[pos:end]))
        pos = skip(data, end)
    return keys
