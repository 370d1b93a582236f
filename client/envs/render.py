"""A picture of one slot of the fleet (the environments' `render()`), drawn with matplotlib.

Top: each EV's SoC after the slot (blue: plugged in, grey: away). Middle: each EV's requested and
applied rate (the battery, the minimum rate and the SoC bounds cut the request). Bottom: the
normalised price over the episode (the fleet's mean over its stations) with the slot marked. The title
gives the date, the slot, g_t (eq. 15) and the range of bus voltages.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

SIZE_IN = (8.0, 6.0)
DPI = 80  # 640 x 480 pixels: a video's usual frame


def slot_figure(info: dict[str, Any], price_norm: NDArray[np.floating], figure: Any = None) -> Any:
    """The slot of `info` (FleetEnv.step's infos) on `figure` (a new matplotlib Figure when None)."""
    from matplotlib.figure import Figure

    fig = figure if figure is not None else Figure(figsize=SIZE_IN, dpi=DPI)
    fig.clear()
    soc, plugged = np.asarray(info["soc"]), np.asarray(info["plugged"], dtype=bool)
    n = soc.size
    evs = np.arange(n)
    top, mid, bottom = fig.subplots(3, 1, gridspec_kw={"height_ratios": [1, 1, 1]})
    top.bar(evs, soc, color=np.where(plugged, "tab:blue", "0.7"))
    top.set(ylim=(0, 1), ylabel="SoC", xticks=[])
    width = 0.4
    mid.bar(evs - width / 2, np.asarray(info["a_requested"]), width, label="requested", color="tab:orange")
    mid.bar(evs + width / 2, np.asarray(info["a_applied"]), width, label="applied", color="tab:green")
    mid.axhline(0, color="k", lw=0.5)
    mid.set(ylabel="rate (1/h)", xlabel="EV")
    mid.legend(loc="upper right", fontsize="small", ncols=2)
    mean_price = np.asarray(price_norm, dtype=np.float64).mean(axis=1)
    bottom.plot(np.arange(mean_price.size), mean_price, color="tab:purple")
    bottom.axvline(int(info["slot"]), color="k", ls="--", lw=1)
    bottom.set(xlabel="slot (h)", ylabel="price (norm.)", xlim=(0, max(mean_price.size - 1, 1)))
    fig.suptitle(f"{info['date']}  slot {int(info['slot'])}  g_t = {float(info['g_mw']):+.3f} MW  "
                 f"|V| {float(info['v_min_pu']):.3f}-{float(info['v_max_pu']):.3f} pu")
    fig.tight_layout()
    return fig


def slot_rgb(info: dict[str, Any], price_norm: NDArray[np.floating]) -> NDArray[np.uint8]:
    """The slot's picture as an (H, W, 3) uint8 array (render mode 'rgb_array')."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = slot_figure(info, price_norm)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


class HumanWindow:
    """Render mode 'human': one pyplot window, redrawn at each slot (needs a display)."""

    def __init__(self) -> None:
        import matplotlib.pyplot as plt

        self._plt = plt
        self.figure = plt.figure(figsize=SIZE_IN, dpi=DPI)

    def show(self, info: dict[str, Any], price_norm: NDArray[np.floating]) -> None:
        slot_figure(info, price_norm, self.figure)
        self._plt.pause(0.001)

    def close(self) -> None:
        self._plt.close(self.figure)
