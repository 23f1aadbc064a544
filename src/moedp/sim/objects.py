"""Object builders shared by tasks: coloured cubes and open-top containers.

Both are robosuite procedural objects, so names, contact geoms and materials follow
robosuite's conventions (root body ``<name>_main``).
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import BoxObject, CompositeObject

COLOURS = {
    "red": (0.85, 0.1, 0.1, 1.0),
    "green": (0.1, 0.7, 0.15, 1.0),
    "blue": (0.1, 0.25, 0.9, 1.0),
    "yellow": (0.95, 0.8, 0.1, 1.0),
    "grey": (0.55, 0.55, 0.58, 1.0),
}


def cube(name: str, half_size: float, rgba) -> BoxObject:
    """A free-jointed cube with enough friction to be lifted by the Panda fingers."""
    return BoxObject(
        name=name,
        size=[half_size] * 3,
        rgba=list(rgba),
        density=500.0,
        friction=(1.5, 0.005, 0.0001),
    )


class Container(CompositeObject):
    """An open-top box (floor + four walls), welded to the table (no joint).

    ``inner_half`` is the half size of the free space inside; ``height`` the wall height
    above the table; the body origin sits at the centre of that volume.
    """

    def __init__(self, name: str, inner_half=(0.09, 0.09), height=0.06, wall=0.01, rgba=COLOURS["grey"]):
        self.inner_half = np.asarray(inner_half, dtype=float)
        self.height = float(height)
        self.wall = float(wall)
        ix, iy = self.inner_half
        h, t = self.height / 2, self.wall / 2
        ox, oy = ix + wall, iy + wall  # outer half sizes
        geoms = {
            # (centre, half size)
            "floor": ((0, 0, -h + t), (ox, oy, t)),
            "wall_xneg": ((-ix - t, 0, 0), (t, oy, h)),
            "wall_xpos": ((ix + t, 0, 0), (t, oy, h)),
            "wall_yneg": ((0, -iy - t, 0), (ix, t, h)),
            "wall_ypos": ((0, iy + t, 0), (ix, t, h)),
        }
        super().__init__(
            name=name,
            total_size=(ox, oy, h),
            geom_types=["box"] * len(geoms),
            geom_locations=[c for c, _ in geoms.values()],
            geom_sizes=[s for _, s in geoms.values()],
            geom_names=list(geoms),
            geom_rgbas=[list(rgba)] * len(geoms),
            locations_relative_to_center=True,
            joints=None,  # fixtures do not move; no free joint keeps the state small
            density=1000.0,
        )
