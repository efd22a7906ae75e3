"""Terminal sparklines: a long per-episode series at a glance, one character per bin."""

from __future__ import annotations

import numpy as np

BARS = "▁▂▃▄▅▆▇█"


def sparkline(
    values: np.ndarray, width: int = 40, *, lo: float | None = None, hi: float | None = None
) -> str:
    """Bin ``values`` (n,) into at most ``width`` means and draw each as a bar; NaN bins are blank.

    ``lo``/``hi`` fix the scale (e.g. 0 and 1 for a success rate); by default the bins' range.
    """
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return ""
    edges = np.linspace(0, len(x), min(width, len(x)) + 1).astype(int)
    means = np.array(
        [
            np.nanmean(x[a:b]) if np.isfinite(x[a:b]).any() else np.nan
            for a, b in zip(edges[:-1], edges[1:], strict=True)
        ]
    )
    finite = means[np.isfinite(means)]
    if finite.size == 0:
        return " " * len(means)
    low = float(finite.min()) if lo is None else lo
    high = float(finite.max()) if hi is None else hi
    span = high - low
    out = []
    for m in means:
        if not np.isfinite(m):
            out.append(" ")
        elif span <= 0:
            out.append(BARS[len(BARS) // 2])
        else:
            level = int(round((min(max(m, low), high) - low) / span * (len(BARS) - 1)))
            out.append(BARS[level])
    return "".join(out)
