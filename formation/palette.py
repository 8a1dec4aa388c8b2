"""One colour per aircraft, the same in the log (Foxglove's 3D and Map panels), the Foxglove
layout and ``formation plot``'s figures: by the aircraft's place in the scenario's ``agents``
list (the log's ``run`` metadata ``agents``), so uav1 is drawn alike everywhere."""

from __future__ import annotations

import colorsys

# The first ten: distinct on the light Map tiles and away from the reference's greys (the
# closest two 28 apart in CIELAB). The next ten: picked greedily from the xkcd colours of
# lightness 25-80 to stay at least 35 from those, from each other and from black, the greys,
# white and the red of the margins: a fleet of up to twenty has a colour per aircraft (the
# log cycled ten, so uav11 had uav1's colour in Foxglove).
_PALETTE_HEX = (
    "#e63333", "#2673e6", "#1ab24c", "#f2991a", "#994ccc",
    "#00b2bf", "#e64ca6", "#8c5926", "#8ca60d", "#1a338c",
    "#0804f9", "#06470c", "#ff08e8", "#ceaefa", "#8c0034",
    "#0add08", "#ff9a8a", "#87ae73", "#107ab0", "#7e4071",
)


def agent_hex(index: int) -> str:
    """``#rrggbb`` of the fleet's ``index``-th aircraft (0-based, in scenario order)."""
    if index < len(_PALETTE_HEX):
        return _PALETTE_HEX[index]
    # Past twenty no palette keeps colours apart; hues a golden angle apart at least give each
    # aircraft of a fleet (ids 1..250) a colour of its own.
    hue = (index * 0.6180339887) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.85, 0.55 if index % 2 else 0.85)
    return f"#{round(r * 255):02x}{round(g * 255):02x}{round(b * 255):02x}"


def agent_rgba(index: int, alpha: float = 1.0) -> tuple[float, float, float, float]:
    """The same colour as RGBA 0..1 (Foxglove's Color)."""
    h = agent_hex(index)
    return (int(h[1:3], 16) / 255.0, int(h[3:5], 16) / 255.0, int(h[5:7], 16) / 255.0, alpha)
