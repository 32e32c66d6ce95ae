"""Weather and daylight: what they do to the cameras (light, tint, sky, fog, rain) and the LiDAR."""

from __future__ import annotations

from dataclasses import dataclass

WEATHERS = ("clear", "cloudy", "wet", "soft_rain", "mid_rain", "hard_rain", "fog")
DAYLIGHTS = ("dawn", "morning", "noon", "sunset", "twilight", "night")


@dataclass(frozen=True)
class Look:
    """brightness: multiplies surface colours; tint: per-channel RGB factor; sky: RGB;
    fog_distance: metres at which fog hides half a surface (inf: none); rain: streak density
    in [0, 1]; wet: road darkening in [0, 1]; sun_elevation, sun_azimuth: radians (shading);
    lidar_noise: range noise std (m); lidar_dropout: fraction of returns lost."""

    brightness: float
    tint: tuple[float, float, float]
    sky: tuple[int, int, int]
    fog_distance: float
    rain: float
    wet: float
    sun_elevation: float
    sun_azimuth: float
    lidar_noise: float
    lidar_dropout: float


_DAYLIGHT = {  # brightness, tint, sky, sun elevation (rad)
    "dawn": (0.65, (1.05, 0.9, 0.85), (190, 150, 160), 0.1),
    "morning": (0.9, (1.0, 0.97, 0.92), (150, 190, 235), 0.5),
    "noon": (1.0, (1.0, 1.0, 1.0), (120, 170, 235), 1.2),
    "sunset": (0.7, (1.15, 0.85, 0.7), (235, 140, 90), 0.08),
    "twilight": (0.4, (0.85, 0.85, 1.1), (70, 70, 120), -0.05),
    "night": (0.18, (0.8, 0.85, 1.15), (12, 14, 30), -0.5),
}
_WEATHER = {  # brightness factor, fog distance, rain, wet, lidar noise, lidar dropout
    "clear": (1.0, float("inf"), 0.0, 0.0, 0.02, 0.0),
    "cloudy": (0.8, float("inf"), 0.0, 0.0, 0.02, 0.0),
    "wet": (0.8, float("inf"), 0.0, 0.5, 0.03, 0.02),
    "soft_rain": (0.7, 120.0, 0.25, 0.6, 0.04, 0.05),
    "mid_rain": (0.6, 80.0, 0.55, 0.8, 0.06, 0.1),
    "hard_rain": (0.5, 50.0, 1.0, 1.0, 0.08, 0.2),
    "fog": (0.75, 25.0, 0.0, 0.2, 0.05, 0.15),
}


def look(weather: str, daylight: str) -> Look:
    if weather not in _WEATHER:
        raise ValueError(f"weather={weather!r}: expected one of {WEATHERS}")
    if daylight not in _DAYLIGHT:
        raise ValueError(f"daylight={daylight!r}: expected one of {DAYLIGHTS}")
    base, tint, sky, elevation = _DAYLIGHT[daylight]
    factor, fog, rain, wet, noise, dropout = _WEATHER[weather]
    grey = weather in ("cloudy", "soft_rain", "mid_rain", "hard_rain", "fog")
    if grey:
        mean = sum(sky) / 3
        sky = tuple(int(0.35 * c + 0.65 * mean * factor) for c in sky)
    return Look(base * factor, tint, sky, fog, rain, wet, elevation, 0.8, noise, dropout)
