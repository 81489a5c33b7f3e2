"""Figures without a display: pyplot on the Agg backend, and a figure written as a PNG atomically."""
from __future__ import annotations

from pathlib import Path

from learner.app.files import write_atomic


def pyplot():
    """matplotlib.pyplot on the Agg backend (imported on first use: the CLI starts without it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: Path, dpi: int) -> Path:
    """Write ``fig`` to ``path`` as a PNG, atomically (a reader never sees half a file)."""
    from matplotlib.layout_engine import PlaceHolderLayoutEngine

    # tight_layout() leaves a placeholder layout engine, for which savefig draws the figure twice (a layout
    # pass, then the pixels); the layout is already done, so one draw gives the same pixels.
    if isinstance(fig.get_layout_engine(), PlaceHolderLayoutEngine):
        fig.set_layout_engine(None)
    write_atomic(Path(path), lambda f: fig.savefig(f, format="png", dpi=dpi))
    return Path(path)
