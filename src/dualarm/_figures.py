"""Figures: one way to make and write them (matplotlib's object API, no pyplot).

    fig = new_figure(figsize=(6.4, 4.2))
    ax = fig.add_subplot()
    ...
    save_png(fig, "out.png", dpi=110)

A :class:`matplotlib.figure.Figure` made here belongs to no pyplot figure manager: nothing
global to close or to leak, safe to draw in any thread, and the command does not import
pyplot (0.2 s). Without matplotlib, :func:`new_figure` raises the one-line ImportError of
:func:`dualarm._optional.require` (``pip install "dualarm[plot]"``).
"""

from __future__ import annotations

import os
from pathlib import Path

from dualarm._files import write_whole
from dualarm._optional import require

__all__ = ["LEFT_COLOR", "PNG_OPTIONS", "RIGHT_COLOR", "new_figure", "save_png", "ticks"]

#: The two arms in every figure: left orange, right blue.
LEFT_COLOR = "#d9730d"
RIGHT_COLOR = "#1f6fb4"

#: Options of the PNG writer: zlib level 1 writes a figure of lines and flat colours in
#: about half the time of the default 6, the same pixels in a file 13-16 % larger.
PNG_OPTIONS = {"compress_level": 1}


def new_figure(**kwargs):
    """A new :class:`matplotlib.figure.Figure` (``kwargs``: its own, e.g. ``figsize``
    in inches, ``dpi``, ``layout``). Raises ImportError naming the extra when matplotlib
    is missing."""
    figure = require("matplotlib.figure", extra="plot", what="figures", plural=True)
    return figure.Figure(**kwargs)


def ticks(*, most: int | str = "auto", integer: bool = False):
    """A tick locator for an axis (``axis.set_major_locator(ticks(...))``): at most
    ``most`` intervals, at whole numbers with ``integer`` (counts)."""
    ticker = require("matplotlib.ticker", extra="plot", what="figures", plural=True)
    return ticker.MaxNLocator(most, integer=integer)


def save_png(fig, path: str | os.PathLike, *, dpi: float | None = None) -> Path:
    """Write ``fig`` as a PNG file at ``path`` (``dpi``: None, the figure's own); returns
    the path. Written whole or not at all (:func:`dualarm._files.write_whole`): a full
    disk leaves no empty or partial figure behind."""
    return write_whole(path, lambda tmp: fig.savefig(
        tmp, dpi=dpi if dpi is not None else "figure", format="png", pil_kwargs=PNG_OPTIONS))
