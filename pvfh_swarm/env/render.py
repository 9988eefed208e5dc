"""The environment's ``rgb_array`` frames: the analyser's trajectory figure of the run so far.

The same map (`draw_map`) and marks (`draw_paths`) as `pvfh-analyze`'s
trajectory figure, drawn on a matplotlib `Figure` of its own (no pyplot
state) and returned as an RGB array. Needs the `analysis` extra (matplotlib).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray

from pvfh_swarm.analysis.plots import DPI, draw_map, draw_paths
from pvfh_swarm.config.scenario import Scenario

FRAME_SIZE_IN = 4.0
"""A frame's side in inches (one panel of the trajectory figure)."""


def trajectory_frame(
    scenario: Scenario,
    paths: Mapping[int, Sequence[tuple[float, float]]],
    contacts: Sequence[tuple[float, float]],
    title: str,
) -> NDArray[np.uint8]:
    """One panel of the trajectory figure: `scenario`'s map, each robot's path, the contacts.

    Returns:
        An (height, width, 3) uint8 RGB image.
    """
    fig = Figure(figsize=(FRAME_SIZE_IN, FRAME_SIZE_IN), dpi=DPI, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    draw_map(ax, scenario)
    arrays = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in paths.values() if p]
    hits = np.asarray(contacts, dtype=np.float64).reshape(-1, 2)
    draw_paths(ax, [(a[:, 0], a[:, 1]) for a in arrays], hits[:, 0], hits[:, 1])
    ax.set_title(title)
    canvas.draw()  # type: ignore[no-untyped-call]
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()  # type: ignore[no-untyped-call]
