"""The compiled last steps of shading (synth._tone) against the OpenCV / NumPy sequence they replaced: sky,
fog, glare, rain, exposure, shoulder, clip, gamma and noise, bit for bit, with and without glare and rain."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sne_kornia.synth._tone import tone


def _reference(rgb, sky_rgb, sky, fog, fog_col, glare, rain, exposure, chroma):
    rgb = cv2.copyTo(sky_rgb, sky.view(np.uint8), rgb.copy())
    tint = (*fog_col.tolist(), 0.0)
    rgb = cv2.add(cv2.multiply(cv2.subtract(rgb, tint), cv2.merge([fog, fog, fog])), tint)
    if glare is not None:
        rgb += glare
    if rain is not None:
        rgb += cv2.merge([rain, rain, rain])
    rgb *= np.float32(exposure)
    rgb = cv2.divide(rgb, rgb * np.float32(0.15) + np.float32(1.0))
    rgb = cv2.sqrt(np.clip(rgb, 0.0, 1.0))
    rgb += chroma
    return rgb


@pytest.mark.parametrize(("with_glare", "with_rain"), [(False, False), (True, False), (False, True), (True, True)])
def test_tone_equals_the_opencv_sequence_bit_for_bit(with_glare, with_rain):
    rng = np.random.default_rng(2)
    h, w = 37, 53
    rgb = (rng.random((h, w, 3), dtype=np.float32) * 4.0 - 0.3).astype(np.float32)  # over-exposed and negative too
    sky_rgb = rng.random((h, w, 3), dtype=np.float32)
    sky = rng.random((h, w)) < 0.3
    fog = np.exp(-rng.random((h, w), dtype=np.float32) * np.float32(2.0))
    fog_col = rng.random(3).astype(np.float32)
    glare = rng.random((h, w, 3), dtype=np.float32) * np.float32(0.5) if with_glare else None
    rain = rng.random((h, w), dtype=np.float32) * np.float32(0.2) if with_rain else None
    chroma = rng.normal(0.0, 0.02, (h, w, 3)).astype(np.float32)
    exposure = float(np.float32(1.7))
    expected = _reference(rgb, sky_rgb, sky, fog, fog_col, glare, rain, exposure, chroma)
    got = tone(rgb, sky_rgb, sky, fog, fog_col, glare, rain, exposure, chroma)
    assert got.dtype == np.float32 and got.shape == (h, w, 3)
    assert np.array_equal(expected.view(np.uint32), got.view(np.uint32))
