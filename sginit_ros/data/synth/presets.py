"""Drive presets. They mirror the paper's failure categories: insufficient
motion (urban), highly dynamic ego-motion (fast, turns), dynamic objects
(dynamic) and textureless areas (lowtexture)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Preset:
    name: str
    speed_range: tuple[float, float]  # m/s, targets drawn uniformly
    curve_yaw_rate: tuple[float, float]  # deg/s for gentle curves
    turns: bool = False  # 90-degree intersections, the first within the first second
    turn_yaw_rate: float = 45.0  # deg/s peak during a turn
    moving_vehicles: bool = False
    texture_strength: float = 1.0  # 1 = textured world, small = plain surfaces
    light: float = 1.0  # global illumination (dim light < 1)
    object_density: float = 1.0  # poles, trees, parked cars
    exposure_change: float = 0.03  # relative amplitude of a slow auto-exposure drift
    noise_sigma: float = 1.0  # sensor noise, grey levels (0..255)
    description: str = ""


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset("urban", (8.0, 12.0), (2.0, 6.0),
               description="KITTI-like city drive, 8-12 m/s, gentle curves"),
        Preset("fast", (20.0, 30.0), (0.5, 2.0), object_density=0.7,
               description="2-3 m per frame at 10 Hz, nearly straight"),
        Preset("turns", (7.0, 9.0), (0.0, 0.0), turns=True,
               description="90-degree intersections at up to 45 deg/s, the first within 1 s"),
        Preset("dynamic", (8.0, 11.0), (1.0, 4.0), moving_vehicles=True,
               description="moving vehicles, some filling a large part of the view"),
        Preset("lowtexture", (8.0, 11.0), (1.0, 4.0), texture_strength=0.15, light=0.45,
               object_density=0.3, exposure_change=0.0,
               description="large plain areas in dim light"),
    )
}


def get_preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") from None
