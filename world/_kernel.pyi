# The compiled loops of world/_kernel.c (see world/kernel.py). Arrays: C-contiguous numpy arrays.
from typing import Any

def paths(
    forms: Any,
    feat: Any,
    dist: Any,
    n_surfaces: int,
    n_edges: int,
    margin: float,
    s_all: Any,
    s_min: Any,
    s_hit: Any,
    hit: Any,
    end: Any,
    /,
) -> None: ...
def cover(
    open: Any,
    side: int,
    nx: int,
    ny: int,
    centre: Any,
    x0: Any,
    y0: Any,
    x1: Any,
    y1: Any,
    cell: float,
    radius: float,
    r2: float,
    /,
) -> int: ...
