"""Shading: albedo with world-space texture, repair patches and (worn) lane markings; sun with hard shadows and
the shade of foliage out of view; headlights and street lamps at night; wet ground (in puddles or everywhere:
darker, with the sun's highlight and the sky mirrored); sky, fog, and camera noise.

Lighting is computed in linear RGB, then exposed and encoded with a gamma of 2 to ``[0, 1]``. Smooth terms
(sky gradient, veiling glare) are evaluated at a quarter resolution and upsampled; per-pixel terms use
OpenCV's vectorised kernels where NumPy would allocate many full-size temporaries.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from sne_kornia.synth._tone import tone
from sne_kornia.synth.geometry import PRIM_FIRST_OBJECT, Hits, shadowed
from sne_kornia.synth.scene import Scene, SemanticClass

_TILE = 256  # texture tile side in texels (the tile is periodic, sampled with wrap-around)
_TEXELS_PER_M = 12.0
_LOWRES = 4


def periodic_noise(rng: np.random.Generator, size: int = _TILE, beta: float = 1.6) -> np.ndarray:
    """Zero-mean, unit-std, seamlessly tileable ``(size, size)`` float32 noise with a ``1 / f^beta`` spectrum."""
    white = rng.standard_normal((size, size), dtype=np.float32)
    field = np.fft.irfft2(np.fft.rfft2(white) * _spectrum(size, beta), s=(size, size))
    field -= field.mean()
    return (field / (field.std() + 1e-12)).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _spectrum(size: int, beta: float) -> np.ndarray:
    """The amplitude filter of :func:`periodic_noise` (float32, no DC), the same for every frame."""
    fy, fx = np.fft.fftfreq(size), np.fft.rfftfreq(size)
    radius = np.sqrt(fy[:, None] ** 2 + fx[None, :] ** 2)
    radius[0, 0] = np.inf  # no DC
    return (1.0 / radius ** (beta / 2.0 + 0.5)).astype(np.float32)


def material_ids(scene: Scene, hits: Hits) -> np.ndarray:
    """``(H, W)`` uint8 index into :func:`palette`: the semantic class for scene surfaces, ``16 + k`` for
    object ``k``."""
    ids = hits.semantic.copy()
    is_obj = hits.prim >= PRIM_FIRST_OBJECT
    ids[is_obj] = (hits.prim[is_obj] - PRIM_FIRST_OBJECT + 16).astype(np.uint8)
    return ids


def palette(scene: Scene) -> np.ndarray:
    """``(1, 256, 3)`` float32 albedo look-up table for :func:`material_ids`."""
    mat = scene.materials
    lut = np.zeros((1, 256, 3), dtype=np.float32)
    lut[0, SemanticClass.ROAD] = mat.road
    lut[0, SemanticClass.SIDEWALK] = mat.sidewalk
    lut[0, SemanticClass.CURB] = mat.curb
    lut[0, SemanticClass.TERRAIN] = mat.terrain
    objects = scene.objects
    if len(objects) > 240:
        raise ValueError(f"at most 240 objects per scene are supported, got {len(objects)}")
    for k, obj in enumerate(objects):
        lut[0, 16 + k] = obj.color
    return lut


def _tiles(rng: np.random.Generator) -> np.ndarray:
    """``(T, T, 3)`` float32 periodic fields: fine texture, and two smooth blob fields (puddles, marking wear,
    canopy shade; repair patches) whose features are metres across."""
    return cv2.merge([periodic_noise(rng), periodic_noise(rng, beta=3.0), periodic_noise(rng, beta=3.0)])


def _channels(x: np.ndarray) -> np.ndarray:
    """``(H, W)`` -> ``(H, W, 3)``, the same plane three times: a factor of an RGB image. NumPy's broadcasting of
    an ``(H, W, 1)`` (or ``(3,)``) operand runs its inner loop over 3 elements, several times slower than two
    operands of one shape (the results are the same, element for element)."""
    return cv2.merge([x, x, x])


def _blend(mask: np.ndarray, lo: float, width: float) -> np.ndarray:
    """A soft threshold: 0 below ``lo``, 1 above ``lo + width``."""
    return np.clip((mask - np.float32(lo)) * np.float32(1.0 / width), 0.0, 1.0)


def albedo(scene: Scene, hits: Hits, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(H, W, 3)`` linear albedo with texture, repair patches, paving joints and (worn) lane markings; the
    ``(H, W, 3)`` fields it was made with (texture, blobs, patch blobs); and the ``(T, T, 3)`` tile of them."""
    mat, road = scene.materials, scene.road
    sem = hits.semantic
    ids = material_ids(scene, hits)
    alb = cv2.LUT(cv2.merge([ids, ids, ids]), palette(scene))

    p = hits.points
    flat = (sem == SemanticClass.ROAD) | (sem == SemanticClass.SIDEWALK) | (sem == SemanticClass.TERRAIN)
    # Ground texture lies in the (X, Z) plane; vertical surfaces use (X + Z, Y).
    scale = np.float32(_TEXELS_PER_M)
    u = np.where(flat, p[0], p[0] + p[2]) * scale
    v = np.where(flat, p[2], p[1]) * scale
    tile = _tiles(rng)
    fields = cv2.remap(tile, u.astype(np.float32), v.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    tex = fields[..., 0]
    gain = tex * np.float32(mat.texture)
    gain += np.float32(1.0)
    np.clip(gain, 0.3, 2.0, out=gain)
    on_road = sem == SemanticClass.ROAD
    if mat.patches > 0 and on_road.any():
        # Repairs: asphalt of another shade in blobs covering about ``patches`` of the road.
        lo = float(np.quantile(tile[..., 2], 1.0 - mat.patches))
        patch = _blend(fields[..., 2], lo, 0.05) * on_road
        gain *= np.float32(1.0) + np.float32(mat.patch_gain - 1.0) * patch
    alb *= _channels(gain)

    s, z = hits.lateral, p[2]
    walk = sem == SemanticClass.SIDEWALK
    if walk.any() and mat.sidewalk_joints:
        pitch = 0.6
        sw, zw = s[walk], z[walk]
        joints = (np.mod(zw, pitch) < 0.025) | (np.mod(sw, pitch) < 0.025)
        rows, cols = np.nonzero(walk)
        alb[rows[joints], cols[joints]] *= 0.8
    if on_road.any() and (mat.centre_line or mat.edge_lines):
        half = 0.5 * road.width
        rows, cols = np.nonzero(on_road)
        sr, zr = np.abs(s[rows, cols]), z[rows, cols]
        marks = np.zeros(sr.shape, dtype=bool)
        if mat.centre_line:
            dash = np.floor(zr / 9.0)
            # A dash is missing where a hash of its index falls below dash_missing (same dashes every frame).
            kept = np.mod(np.sin(dash * 12.9898 + 78.233 * mat.dash_missing) * 43758.5453, 1.0) >= mat.dash_missing
            marks |= (sr < 0.07) & (np.mod(zr, 9.0) < 3.0) & kept
        if mat.edge_lines:
            marks |= (sr > half - 0.35) & (sr < half - 0.2)
        if marks.any():
            r, c = rows[marks], cols[marks]
            paint = mat.marking.astype(np.float32) * np.clip(1.0 + 0.3 * tex[r, c], 0.5, 1.3)[:, None]
            # Worn paint: blotches where the asphalt shows through, more of them the higher the wear.
            cover = np.clip(1.0 - mat.marking_wear * (1.0 + fields[r, c, 1] + 0.5 * tex[r, c]), 0.0, 1.0)[:, None]
            alb[r, c] = cover * paint + (1.0 - cover) * alb[r, c]
    return alb, fields, tile


def rain_streaks(size: tuple[int, int], rng: np.random.Generator, density: float) -> np.ndarray:
    """``(H, W)`` float32 additive layer of short, slanted, motion-blurred rain streaks."""
    h, w = size
    layer = np.zeros((h, w), np.float32)
    count = int(density * 500 * (h * w) / (375 * 1242)) + 1
    scale = h / 375.0
    slant = rng.uniform(-0.3, 0.3)
    xs, ys = rng.uniform(0, w, count), rng.uniform(0, h, count)
    lengths = rng.uniform(10, 35, count) * scale
    values = rng.uniform(0.05, 0.18, count)
    for x, y, ln, val in zip(xs, ys, lengths, values):
        end = (int(x + slant * ln), int(y + ln))
        cv2.line(layer, (int(x), int(y)), end, float(val), 1, cv2.LINE_AA)
    return cv2.GaussianBlur(layer, (0, 0), max(0.6 * scale, 0.3))


def _lowres_dirs(scene: Scene, rays: np.ndarray) -> np.ndarray:
    """Unit ray directions at 1 / _LOWRES resolution, ``(3, h, w)``."""
    d = rays[:, _LOWRES // 2 :: _LOWRES, _LOWRES // 2 :: _LOWRES]
    return d / np.sqrt((d * d).sum(axis=0))


def _upsample(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    return cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_LINEAR)


def _sky_and_glare(scene: Scene, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Smooth terms at low resolution, upsampled: the sky colour and the sun's veiling glare."""
    lt = scene.lighting
    d = _lowres_dirs(scene, rays)
    up = np.clip(d[1] * 3.0, 0.0, 1.0) ** 0.7
    zen, hor = lt.sky_zenith.astype(np.float32), lt.sky_horizon.astype(np.float32)
    sky = hor + (zen - hor) * up[..., None]
    glare = None
    L = lt.sun_dir.astype(np.float32)
    if lt.glare > 0 and L[1] > -0.05:
        cosang = np.einsum("i,ihw->hw", L, d)
        # A bright disc (sky only, added below) and a wide halo over everything.
        disc = 4.0 * np.exp((cosang - 1.0) / 0.0015)
        sky = sky + (lt.glare * disc)[..., None] * lt.sun_color.astype(np.float32)
        halo = (lt.glare * 0.35) * np.exp((cosang - 1.0) / 0.04)
        glare = _upsample(halo[..., None] * lt.sun_color.astype(np.float32), scene.camera.size)
    return _upsample(sky.astype(np.float32), scene.camera.size), glare


def canopy_shade(hits: Hits, light: np.ndarray, cover: float, height: float, blobs: np.ndarray) -> np.ndarray:
    """``(H, W)`` float32 in ``[0, 1]``: shade of foliage outside the view, a layer of blobs at ``height`` metres
    covering about ``cover`` of the sky, projected along the light onto everything below it."""
    p = hits.points
    up = np.float32(height) - p[1]
    reach = up / np.float32(light[1])  # distance along the light to the canopy layer
    scale = np.float32(_TEXELS_PER_M * 0.5)
    u = (p[0] + reach * np.float32(light[0])) * scale
    v = (p[2] + reach * np.float32(light[2])) * scale
    field = cv2.remap(blobs, u.astype(np.float32), v.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    shade = _blend(field, float(np.quantile(blobs, 1.0 - cover)), 0.15)
    shade[(up <= 0) | (hits.prim < 0)] = 0.0
    return shade


def shade(scene: Scene, hits: Hits, rng: np.random.Generator, rays: np.ndarray | None = None) -> np.ndarray:
    """Render the frame: ``(H, W, 3)`` float32 RGB in ``[0, 1]``.

    Args:
        scene: the scene (its lighting and materials are used).
        hits: the primary ray hits from :func:`sne_kornia.synth.geometry.raycast`.
        rng: the frame's generator (texture and noise).
        rays: the ``scene.camera.rays()`` used for ``hits`` (recomputed when omitted).
    """
    lt, cam = scene.lighting, scene.camera
    h, w = cam.size
    d = (cam.rays(np.float32) if rays is None else rays).astype(np.float32, copy=False)
    n = hits.normals.astype(np.float32, copy=False)
    depth = hits.depth.astype(np.float32, copy=False)
    sky = hits.prim < 0
    L = lt.sun_dir.astype(np.float32)

    alb, fields, tile = albedo(scene, hits, rng)
    ndotl = np.maximum(L[0] * n[0] + L[1] * n[1] + L[2] * n[2], 0.0)
    if lt.sun_color.max() > 0.15 and L[1] > 0.0:
        lit = (~sky) & (ndotl > 0) & (depth < 150.0)
        ndotl[shadowed(scene, hits, lt.sun_dir, lit)] = 0.0
        if lt.canopy > 0 and L[1] > 0.05:
            ndotl *= np.float32(1.0) - canopy_shade(hits, L, lt.canopy, lt.canopy_height, tile[..., 1])
    ground = (hits.semantic == SemanticClass.ROAD) | (hits.semantic == SemanticClass.SIDEWALK)
    ground |= hits.semantic == SemanticClass.CURB
    wet = None
    if lt.wetness > 0.05:
        # Wet asphalt is darker (water fills its pores) and mirrors the light; in puddles and wet tracks only
        # where ``puddles``, about half the ground.
        wet = np.where(ground, np.float32(lt.wetness), np.float32(0.0))
        if lt.puddles:
            wet *= _blend(fields[..., 1], float(np.quantile(tile[..., 1], 0.5)), 0.4)
        alb *= _channels(np.float32(1.0) - np.float32(0.5) * wet)
    # Scalar light terms, mixed into RGB by one 3 x k colour matrix (cv2.transform).
    terms = [np.float32(0.6) + np.float32(0.4) * np.maximum(n[1], 0.0), ndotl]
    colours = [lt.ambient, lt.sun_color]
    dist = None
    if lt.headlights > 0 or lt.street_lamps > 0:
        dist = depth * np.sqrt((d * d).sum(axis=0))
    if lt.headlights > 0:
        # Two low beams at the camera: a cone below the horizon, inverse-square fall-off.
        xc = (np.arange(w, dtype=np.float32) - cam.K[0, 2]) / cam.K[0, 0]
        yc = (np.arange(h, dtype=np.float32) - cam.K[1, 2]) / cam.K[1, 1]
        cone = np.exp(-((xc / 0.45) ** 2))[None, :] * np.exp(-(((yc - 0.12) / 0.12) ** 2))[:, None]
        facing = np.maximum(-(n[0] * d[0] + n[1] * d[1] + n[2] * d[2]), 0.0) * depth / np.maximum(dist, 1e-3)
        terms.append((lt.headlights * cone * facing / (1.0 + (dist / 6.0) ** 2)).astype(np.float32))
        colours.append(np.array([1.0, 0.95, 0.85]))
    poles = [c for c in scene.cylinders if c.cls == SemanticClass.POLE]
    if lt.street_lamps > 0 and poles:
        p = hits.points
        glow = np.zeros((h, w), np.float32)
        for pole in sorted(poles, key=lambda c: c.z)[:4]:
            rx, ry, rz = pole.x - p[0], pole.y1 - p[1], pole.z - p[2]
            r2 = rx * rx + ry * ry + rz * rz
            cos = np.maximum(rx * n[0] + ry * n[1] + rz * n[2], 0.0) / np.sqrt(r2 + 1e-6)
            glow += (lt.street_lamps * cos / (1.0 + r2 / 9.0)).astype(np.float32)
        terms.append(glow)
        colours.append(np.array([1.0, 0.8, 0.5]))
    M = np.stack(colours, axis=1).astype(np.float32)  # (3, k)
    light = cv2.transform(cv2.merge(terms), M)
    rgb = cv2.multiply(alb, light)
    if wet is not None:
        # Only the rows that hold wet ground: the road's band below the horizon.
        rows = np.flatnonzero((wet > 0).any(axis=1))
        band = slice(int(rows[0]), int(rows[-1]) + 1) if rows.size else slice(0, 0)
        db, nb, wb, gb = d[:, band], n[:, band], wet[band], ground[band]
        rgb_band = rgb[band]  # a view: the in-place ops below write into rgb
        inv = 1.0 / np.sqrt((db * db).sum(axis=0))
        if L[1] > 0:
            # Wet asphalt: a tight highlight of the sun (Blinn-Phong, exponent ~60) hiding the road texture.
            hx, hy, hz = L[0] - db[0] * inv, L[1] - db[1] * inv, L[2] - db[2] * inv
            nh = (nb[0] * hx + nb[1] * hy + nb[2] * hz) / np.sqrt(hx * hx + hy * hy + hz * hz + 1e-9)
            spec = np.where(gb & (ndotl[band] > 0), np.exp(60.0 * (nh - 1.0)), 0.0).astype(np.float32)
            spec *= wb
            rgb_band += cv2.merge([spec * np.float32(c) for c in lt.sun_color])
        if lt.wetness > 0.3:
            # A wet surface mirrors the sky, most at grazing angles (Schlick's Fresnel term): the far road
            # turns sky-coloured and its texture disappears.
            cos = np.clip(-(nb[0] * db[0] + nb[1] * db[1] + nb[2] * db[2]) * inv, 0.0, 1.0)
            fresnel = np.where(gb, np.float32(0.04) + np.float32(0.96) * (1.0 - cos) ** 5, 0.0)
            fresnel *= np.float32(0.6) * wb
            rgb_band *= _channels(np.float32(1.0) - fresnel)
            rgb_band += cv2.merge([fresnel * np.float32(c) for c in lt.sky_horizon])
    sky_rgb, glare = _sky_and_glare(scene, d)
    fog = np.exp(np.float32(-lt.fog_density) * np.where(sky, np.float32(500.0), depth))
    fog_col = (lt.fog_color * (0.3 + 0.7 * min(1.0, float(lt.ambient.mean()) * 1.5))).astype(np.float32)
    rain = rain_streaks(cam.size, rng, lt.rain) if lt.rain > 0 else None
    # Sensor grain: uniform with the wanted std (cheaper to draw than Gaussian), plus coarse colour noise.
    grain = (rng.random((h, w), dtype=np.float32) - np.float32(0.5)) * np.float32(lt.noise * np.sqrt(12.0))
    chroma = cv2.resize(rng.standard_normal((h // 4 + 1, w // 4 + 1, 3), dtype=np.float32), (w, h))
    chroma *= np.float32(0.3 * lt.noise)
    chroma += _channels(grain)
    # Sky, fog, glare, rain, exposure, a soft shoulder before the clip, gamma 2, then the noise: one pass.
    rgb = tone(rgb, sky_rgb, sky, fog, fog_col, glare, rain, float(np.float32(lt.exposure)), chroma)
    rgb = cv2.GaussianBlur(rgb, (3, 3), 0.6)
    return np.clip(rgb, 0.0, 1.0)
