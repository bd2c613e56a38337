"""Lighting conditions: which ones a frame may be drawn under (and how often), and the lights of each.

A frame's condition is drawn from its own generator before anything else of its scene, with the weights of
:func:`condition_weights`; restricting the conditions (``conditions=("day", "sunset")``) keeps that single draw,
so the rest of the frame's random stream is unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

CONDITIONS = ("day", "sunset", "night", "fog", "rain")
# How often each condition is drawn when none is chosen: day most often, the others equally.
DEFAULT_WEIGHTS = {"day": 0.4, "sunset": 0.15, "night": 0.15, "fog": 0.15, "rain": 0.15}

Conditions = Sequence[str] | Mapping[str, float]


def _unknown(value: object) -> ValueError:
    return ValueError(f"unknown lighting condition {value!r}; the conditions are {', '.join(CONDITIONS)}")


def condition_weights(conditions: Conditions | None = None) -> dict[str, float]:
    """The probability of each condition a frame is drawn under, in :data:`CONDITIONS` order.

    Args:
        conditions: ``None`` (all, :data:`DEFAULT_WEIGHTS`); a sequence of names (the default weights of those,
            renormalised: ``("day", "sunset")`` -> day 0.727, sunset 0.273); or a mapping ``name -> weight``
            (weights > 0, normalised: ``{"night": 1, "fog": 1, "rain": 1}`` is uniform). A single name as a
            string is accepted too.

    Returns:
        ``{name: probability}`` summing to 1, only the allowed names, in :data:`CONDITIONS` order (so the
        order in which they were given does not change the frames).

    Raises:
        ValueError: empty, an unknown or repeated name, or a weight that is not a finite number > 0.

    Example:
        >>> condition_weights(["sunset", "day"])
        {'day': 0.7272727272727273, 'sunset': 0.2727272727272727}
    """
    if conditions is None:
        return dict(DEFAULT_WEIGHTS)
    if isinstance(conditions, str):
        conditions = [c.strip() for c in conditions.split(",")]
    if isinstance(conditions, Mapping):
        given = list(conditions.items())
    else:
        try:
            given = [(name, DEFAULT_WEIGHTS.get(name, 0.0) if isinstance(name, str) else 0.0) for name in conditions]
        except TypeError:
            raise ValueError(
                f"conditions must be None, a sequence of names or a mapping name -> weight; got {conditions!r}"
            ) from None
    if not given:
        raise ValueError(f"conditions must name at least one of {', '.join(CONDITIONS)}; got an empty {conditions!r}")
    weights: dict[str, float] = {}
    for name, w in given:
        if not isinstance(name, str) or name not in CONDITIONS:
            raise _unknown(name)
        if name in weights:
            raise ValueError(f"lighting condition {name!r} is given twice in conditions {conditions!r}")
        try:
            w = float(w)
        except (TypeError, ValueError):
            raise ValueError(f"the weight of condition {name!r} must be a number > 0, got {w!r}") from None
        if not (math.isfinite(w) and w > 0):
            raise ValueError(f"the weight of condition {name!r} must be a finite number > 0, got {w!r}")
        weights[name] = w
    total = sum(weights.values())
    return {name: weights[name] / total for name in CONDITIONS if name in weights}


def draw_condition(rng: np.random.Generator, weights: Mapping[str, float] | None = None) -> str:
    """Draw one condition with ``weights`` (from :func:`condition_weights`; ``None``: the defaults).

    Exactly one draw of ``rng``, whatever the weights, so the rest of a frame's stream does not depend on them.
    """
    w = DEFAULT_WEIGHTS if weights is None else weights
    names = list(w)
    return str(names[int(rng.choice(len(names), p=np.array([w[n] for n in names])))])


@dataclass(frozen=True)
class Lighting:
    """Illumination and atmosphere of one frame."""

    condition: str
    sun_dir: np.ndarray  # unit vector towards the sun (world)
    sun_color: np.ndarray
    ambient: np.ndarray
    sky_zenith: np.ndarray
    sky_horizon: np.ndarray
    fog_density: float  # 1 / m
    fog_color: np.ndarray
    headlights: float  # intensity of the car's own headlights (night)
    street_lamps: float  # intensity of the pole-top lamps (night)
    wetness: float  # 0 dry .. 1 wet road (specular glare)
    glare: float  # veiling glare around the sun
    noise: float  # image noise sigma
    exposure: float
    rain: float = 0.0  # density of rain streaks (0 none .. 1 heavy)
    puddles: bool = False  # wetness in patches (puddles, wet tracks) rather than everywhere
    canopy: float = 0.0  # share of the ground in the shade of foliage outside the view (0: none)
    canopy_height: float = 8.0  # metres: height of that foliage, which sets where its shadows fall


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def sample_lighting(rng: np.random.Generator, condition: str) -> Lighting:
    """Draw the light, sky, atmosphere and camera-noise settings of one frame under ``condition``."""
    azimuth = rng.uniform(-np.pi, np.pi)
    if condition == "day":
        elev = rng.uniform(np.radians(12), np.radians(65))
        # Half of the days have the sun beside the road: the shadows of what stands there cross it.
        if rng.random() < 0.5:
            azimuth = rng.choice([-1.0, 1.0]) * rng.uniform(np.radians(50), np.radians(130))
        sun_color = np.array([1.0, 0.97, 0.9]) * rng.uniform(2.2, 3.0)
        ambient = np.array([0.55, 0.62, 0.75]) * rng.uniform(0.5, 0.8)
        zenith, horizon = np.array([0.25, 0.45, 0.85]), np.array([0.7, 0.8, 0.95])
        fog, fog_color = rng.uniform(0.001, 0.004), np.array([0.75, 0.8, 0.9])
        head, lamps, wet, glare, noise, exposure = 0.0, 0.0, rng.uniform(0, 0.2), rng.uniform(0, 0.3), 0.01, 0.85
    elif condition == "sunset":
        elev = rng.uniform(np.radians(2), np.radians(12))
        # Low sun often roughly ahead: long shadows towards the camera and glare in the image.
        azimuth = rng.uniform(-0.8, 0.8) if rng.random() < 0.6 else azimuth
        sun_color = np.array([1.0, 0.6, 0.3]) * rng.uniform(2.0, 3.0)
        ambient = np.array([0.45, 0.4, 0.5]) * rng.uniform(0.3, 0.55)
        zenith, horizon = np.array([0.25, 0.3, 0.6]), np.array([1.0, 0.6, 0.35])
        fog, fog_color = rng.uniform(0.003, 0.008), np.array([0.9, 0.65, 0.45])
        head, lamps, wet, glare, noise, exposure = 0.0, 0.0, rng.uniform(0, 0.4), rng.uniform(0.4, 1.0), 0.015, 0.9
    elif condition == "night":
        elev = rng.uniform(np.radians(20), np.radians(60))  # the moon: a weak directional light
        sun_color = np.array([0.6, 0.7, 1.0]) * rng.uniform(0.03, 0.08)
        ambient = np.array([0.3, 0.32, 0.4]) * rng.uniform(0.03, 0.07)
        zenith, horizon = np.array([0.01, 0.015, 0.04]), np.array([0.05, 0.05, 0.08])
        fog, fog_color = rng.uniform(0.005, 0.012), np.array([0.04, 0.04, 0.06])
        head, lamps = rng.uniform(8.0, 14.0), rng.uniform(1.0, 3.0) * (rng.random() < 0.7)
        wet, glare, noise, exposure = rng.uniform(0, 0.7), 0.0, 0.03, 1.0
    elif condition == "fog":
        elev = rng.uniform(np.radians(20), np.radians(60))
        sun_color = np.array([1.0, 1.0, 1.0]) * rng.uniform(0.2, 0.6)
        ambient = np.array([0.75, 0.77, 0.8]) * rng.uniform(0.7, 1.0)
        zenith, horizon = np.array([0.7, 0.72, 0.75]), np.array([0.8, 0.8, 0.82])
        fog, fog_color = rng.uniform(0.015, 0.05), np.array([0.78, 0.8, 0.82]) * rng.uniform(0.8, 1.0)
        head, lamps, wet, glare, noise, exposure = 0.0, 0.0, rng.uniform(0.4, 1.0), 0.0, 0.02, 0.85
    elif condition == "rain":
        elev = rng.uniform(np.radians(20), np.radians(60))
        sun_color = np.array([1.0, 1.0, 1.0]) * rng.uniform(0.1, 0.3)
        ambient = np.array([0.6, 0.63, 0.68]) * rng.uniform(0.5, 0.8)
        zenith, horizon = np.array([0.45, 0.47, 0.5]), np.array([0.62, 0.63, 0.66])
        fog, fog_color = rng.uniform(0.006, 0.015), np.array([0.6, 0.62, 0.65])
        head, lamps, wet, glare, noise, exposure = 0.0, 0.0, rng.uniform(0.8, 1.0), 0.0, 0.02, 0.9
        rain = float(rng.uniform(0.4, 1.0))
    else:
        raise ValueError(f"condition must be one of {CONDITIONS}, got {condition!r}")
    if condition != "rain":
        rain = 0.0
    puddles = bool(rng.random() < 0.5)
    if condition in ("day", "sunset") and rng.random() < 0.25:
        wet = rng.uniform(0.5, 0.9)  # after the rain: wet, darkened asphalt under a clear sky
    canopy = float(rng.uniform(0.25, 0.6)) if rng.random() < 0.35 else 0.0
    canopy_height = float(rng.uniform(5.0, 10.0))
    sun = np.array([np.sin(azimuth) * np.cos(elev), np.sin(elev), np.cos(azimuth) * np.cos(elev)])
    return Lighting(
        condition=condition,
        sun_dir=_unit(sun),
        sun_color=sun_color,
        ambient=ambient,
        sky_zenith=zenith,
        sky_horizon=horizon,
        fog_density=float(fog),
        fog_color=fog_color,
        headlights=float(head),
        street_lamps=float(lamps),
        wetness=float(wet),
        glare=float(glare),
        noise=float(noise),
        exposure=float(exposure),
        rain=rain,
        puddles=puddles,
        canopy=canopy,
        canopy_height=canopy_height,
    )
