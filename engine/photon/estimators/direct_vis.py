"""`direct-vis`: direct visualisation of the photon map (the paper's method, section 4).

The eye's visible point (the first diffuse hit, through specular chains) gathers every
stored photon within the radius: direct light, caustics and indirect light all come from
the one photon map, L = f * sum(power) / (pi r^2). With --progressive the radius shrinks
from pass to pass (Knaus & Zwicker 2011). No parameters.
"""
from __future__ import annotations

from .registry import Estimator, NoParams, register


@register
class DirectVis(Estimator):
    name = "direct-vis"
    Params = NoParams
