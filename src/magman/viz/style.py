"""Small conventions every figure shares (docs/display.md): legends off the data."""

from __future__ import annotations

import math


def legend_above(ax, **options) -> None:
    """The axis's legend in rows above it, off the data; a title already set moves up over it.

    Call it after the axis's title (constrained layout then makes room for both).
    """
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    fontsize = options.pop("fontsize", 7)
    ncol = options.pop("ncol", min(len(handles), 4))
    ax.legend(handles, labels, loc="lower left", bbox_to_anchor=(0.0, 1.0), frameon=False, fontsize=fontsize,
              ncol=ncol, borderaxespad=0.2, handlelength=1.6, **options)
    rows = math.ceil(len(handles) / ncol)
    pad = 6.0 + rows * 1.45 * fontsize
    for loc, text in (("center", ax.title), ("left", ax._left_title), ("right", ax._right_title)):
        if text.get_text():
            ax.set_title(text.get_text(), loc=loc, pad=pad, fontsize=text.get_fontsize())
