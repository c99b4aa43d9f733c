"""The view's saliency colours: the absolute scale of shared/heat.py, re-exported.

The mapping lives in shared/ so that `perceive --overlay` (services/perception/overlay.py) and
this view colour a score the same way without the perception service importing the CLI package.
"""

from __future__ import annotations

from shared.heat import ALPHA, COLORMAP, COLORMAP_NAME, LUT, SCALE, colorbar, heat_rgba, scale_text, to_index

__all__ = ["ALPHA", "COLORMAP", "COLORMAP_NAME", "LUT", "SCALE", "colorbar", "heat_rgba", "scale_text", "to_index"]
