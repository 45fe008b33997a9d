"""``output.photo_blend``: novel views blended from the captured photos by the map's depth.

The parameters of :mod:`panoimager_ros.splat.photo_blend` (what ``panoimager render --blend photos``
draws); a light module so that the config tree imports no renderer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from panoimager_ros.core.errors import ConfigError

KEY = "output.photo_blend."


@dataclass
class PhotoBlendConfig:
    """How the photos are weighted and which geometry places them (splat/photo_blend.py)."""

    enabled: bool = True  # refine writes inputs/ (the panoramas as processed), which `panoimager render` blends
    exposure: bool = True  # the captures' colours are first brought to agree, one gain per capture and channel
    #   (splat/blend_exposure.py), at the levels of the captures nearest to the view
    room: bool = True  # also place the photos on a planar room fitted to the map's points, where they agree better
    depth_tolerance: float = 0.3  # relative depth agreement for a photo to see a point
    angle_sigma_deg: float = 20.0  # Gaussian width (deg) of the angle between the target's and a photo's rays
    distance_floor_m: float = 0.1  # map units added to a capture's distance from the target before it is inverted
    render_weight: float = 1e-9  # weight of the Gaussian render: it shows only where no photo sees
    window: int = 15  # pixels over which the geometries' colour spreads are averaged before one is picked
    pick_softness: float = 0.0  # 0: each pixel takes the geometry whose photos agree best; > 0: geometries that agree
    #   nearly as well mix in, by exp(-(spread - least) / (this x least)) (splat/photo_blend.candidate_shares)
    lone_photo_spread: float = 2.0  # where one photo alone sees a pixel at a geometry, its spread there is this x
    #   its squared colour distance from the map's own render (a photo always agrees with itself); 0: no penalty
    room_seen_tolerance: float = 0.05  # the room is fitted to the opaque Gaussians some capture sees: no further
    #   along its ray than (1 + this) x its rendered depth (hidden ones pull the walls out)
    floor_sweep: float = 0.3  # the room's floor is searched over (1 +- this) x the map's for where the photos agree
    #   (splat/room_floor.py; 0: the map's floor)
    floor_nadir_deg: float = 20.0  # directions this close to a capture's nadir (a tripod, a robot body) stay out of it
    floor_sweep_height: int = 128  # ERP rows the photos are compared at in that search

    def __post_init__(self) -> None:  # validated on construction (and by config_tree.revalidate)
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field (full dotted key)."""
        for name in ("enabled", "exposure", "room"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(KEY + name, f"expected true|false, got {getattr(self, name)!r}")
        for name, zero in (("depth_tolerance", False), ("angle_sigma_deg", False), ("distance_floor_m", False),
                           ("render_weight", False), ("room_seen_tolerance", False), ("pick_softness", True),
                           ("lone_photo_spread", True)):  # zero: whether 0 itself is allowed
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and (value >= 0 if zero else value > 0)):
                raise ConfigError(KEY + name, f"expected a finite number {'>=' if zero else '>'} 0, got {value!r}")
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 1:
            raise ConfigError(KEY + "window", f"expected an integer >= 1, got {self.window!r}")
        if isinstance(self.floor_sweep, bool) or not isinstance(self.floor_sweep, (int, float)) or not (
                0.0 <= self.floor_sweep < 1.0):
            raise ConfigError(KEY + "floor_sweep", f"expected a number in [0, 1), got {self.floor_sweep!r}")
        if isinstance(self.floor_nadir_deg, bool) or not isinstance(self.floor_nadir_deg, (int, float)) or not (
                0.0 <= self.floor_nadir_deg <= 50.0):
            raise ConfigError(KEY + "floor_nadir_deg", f"expected a number in [0, 50], got {self.floor_nadir_deg!r}")
        if isinstance(self.floor_sweep_height, bool) or not isinstance(self.floor_sweep_height, int) or (
                self.floor_sweep_height < 16):
            raise ConfigError(KEY + "floor_sweep_height", f"expected an integer >= 16, got {self.floor_sweep_height!r}")
