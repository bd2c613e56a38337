"""The last per-pixel steps of :func:`sne_kornia.synth.appearance.shade`, in one pass compiled by Numba: the sky
where no surface was hit, fog, veiling glare, rain, exposure, the soft shoulder, the clip, gamma 2 and the sensor
noise. Bit for bit the OpenCV / NumPy sequence it replaced (``copyTo``, ``subtract`` / ``multiply`` / ``add``
with the fog, ``+=``, ``divide``, ``clip``, ``sqrt``; tested against it): each is one correctly rounded float32
operation per element, done here in the same order (OpenCV's ``divide`` gives 0 for a zero divisor, as here).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _kernel(rgb, sky_rgb, sky, fog, tint, glare, rain, chroma, consts, out):  # pragma: no cover - compiled
    exposure, shoulder, one, zero = consts[0], consts[1], consts[2], consts[3]
    has_glare, has_rain = glare.shape[0] > 0, rain.shape[0] > 0
    height, width = sky.shape
    for r in range(height):
        for c in range(width):
            f = fog[r, c]
            for k in range(3):
                v = sky_rgb[r, c, k] if sky[r, c] else rgb[r, c, k]
                v = (v - tint[k]) * f + tint[k]  # rgb * fog + fog_col * (1 - fog)
                if has_glare:
                    v = v + glare[r, c, k]
                if has_rain:
                    v = v + rain[r, c]
                v = v * exposure
                den = v * shoulder + one
                v = v / den if den != zero else zero
                v = zero if v < zero else (one if v > one else v)
                out[r, c, k] = np.sqrt(v) + chroma[r, c, k]


def tone(
    rgb: np.ndarray,
    sky_rgb: np.ndarray,
    sky: np.ndarray,
    fog: np.ndarray,
    fog_colour: np.ndarray,
    glare: np.ndarray | None,
    rain: np.ndarray | None,
    exposure: float,
    chroma: np.ndarray,
) -> np.ndarray:
    """``(H, W, 3)`` float32: ``sqrt(clip(s / (0.15 s + 1), 0, 1)) + chroma`` with
    ``s = exposure ((x - fog_colour) fog + fog_colour + glare + rain)`` and ``x`` the sky's colour where ``sky``,
    else ``rgb``'s.

    Args:
        rgb: ``(H, W, 3)`` float32 lit surfaces.
        sky_rgb: ``(H, W, 3)`` float32 sky colour.
        sky: ``(H, W)`` bool, where no surface was hit.
        fog: ``(H, W)`` float32 transmittance.
        fog_colour: ``(3,)`` float32.
        glare: ``(H, W, 3)`` float32 veiling glare, or ``None``.
        rain: ``(H, W)`` float32 rain streaks (added to each channel), or ``None``.
        exposure: the exposure factor.
        chroma: ``(H, W, 3)`` float32 sensor noise, added after the gamma.
    """
    empty3, empty2 = np.zeros((0, 0, 3), np.float32), np.zeros((0, 0), np.float32)
    consts = np.array([exposure, 0.15, 1.0, 0.0], np.float32)
    out = np.empty(rgb.shape, np.float32)
    glare = empty3 if glare is None else glare
    rain = empty2 if rain is None else rain
    _kernel(rgb, sky_rgb, sky, fog, fog_colour.astype(np.float32), glare, rain, chroma, consts, out)
    return out
