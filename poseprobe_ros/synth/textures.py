"""Textures for the synthetic scenes: scikit-image sample photos and procedural patterns.

Convention: every texture is float32 [h, w, 3] in [0, 1], row 0 at the top (v = 0).
Nothing is downloaded: only the images scikit-image ships in its wheel are used.
"""
from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
import skimage.data

# Photos shipped inside the scikit-image wheel (no pooch download needed).
PHOTOS = ("astronaut", "chelsea", "coffee", "rocket", "stereo_motorcycle", "hubble_deep_field", "immunohistochemistry")
# bright, detailed photos for the probe (the Hubble field is mostly black: too few features)
PROBE_PHOTOS = ("astronaut", "chelsea", "coffee", "rocket", "stereo_motorcycle", "immunohistochemistry")
GRAY_PHOTOS = ("camera", "coins", "page", "text", "brick", "grass", "gravel", "moon")


@lru_cache(maxsize=None)
def _photo(name: str) -> np.ndarray:
    """A scikit-image sample image as float32 [h, w, 3] in [0, 1]."""
    img = getattr(skimage.data, name)()
    if isinstance(img, tuple):  # stereo_motorcycle returns (left, right, disparity)
        img = img[0]
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    img = img[:, :, :3].astype(np.float32)
    return img / 255.0


def _resize(img: np.ndarray, size: int) -> np.ndarray:
    # INTER_AREA: downsampling without aliasing, so the texture is the band-limited signal we sample.
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA).astype(np.float32)


def photo_crop(rng: np.random.Generator, size: int, names: tuple[str, ...] = PHOTOS,
               min_frac: float = 0.5) -> np.ndarray:
    """A random square crop (min_frac-100 % of the shorter side) of a random colour photo."""
    img = _photo(str(rng.choice(names)))
    h, w = img.shape[:2]
    side = int(min(h, w) * rng.uniform(min_frac, 1.0))
    y0 = int(rng.integers(0, h - side + 1))
    x0 = int(rng.integers(0, w - side + 1))
    return _resize(img[y0 : y0 + side, x0 : x0 + side], size)


def tinted(rng: np.random.Generator, name: str, size: int, colour: np.ndarray) -> np.ndarray:
    """A grey sample image (brick, grass, gravel, ...) multiplied by a colour, contrast kept."""
    img = _resize(_photo(name), size)
    grey = img.mean(axis=2, keepdims=True)
    grey = (grey - grey.mean()) / (grey.std() + 1e-6) * 0.18 + 0.55
    return np.clip(grey * np.asarray(colour, np.float32)[None, None, :] * 1.6, 0.0, 1.0)


def fractal_noise(rng: np.random.Generator, size: int, octaves: int = 5, base: int = 4) -> np.ndarray:
    """Value noise summed over octaves (1/f amplitude), float32 [size, size] in [0, 1]."""
    out = np.zeros((size, size), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = base * 2**o
        grid = rng.random((cells, cells)).astype(np.float32)
        # wrap padding so the noise tiles seamlessly on repeated surfaces
        grid = np.pad(grid, 2, mode="wrap")
        up = cv2.resize(grid, (size * (cells + 4) // cells,) * 2, interpolation=cv2.INTER_CUBIC)
        off = 2 * size // cells
        out += amp * up[off : off + size, off : off + size]
        total += amp
        amp *= 0.55
    out /= total
    return np.clip((out - out.min()) / (np.ptp(out) + 1e-6), 0.0, 1.0)


def palette_noise(rng: np.random.Generator, size: int, base: int | None = None) -> np.ndarray:
    """Fractal noise mapped through a random three-colour palette (marble/cloud look)."""
    base = int(rng.integers(2, 6)) if base is None else base
    n = fractal_noise(rng, size, octaves=6, base=base)[:, :, None]
    c = rng.random((3, 3)).astype(np.float32)
    lo = np.clip(1.0 - 2.0 * n, 0, 1)
    hi = np.clip(2.0 * n - 1.0, 0, 1)
    return lo * c[0] + (1 - lo - hi) * c[1] + hi * c[2]


def wood(rng: np.random.Generator, size: int) -> np.ndarray:
    """Planks with grain lines along their length, gently warped; tiles seamlessly along both axes."""
    warp = fractal_noise(rng, size, octaves=2, base=2)
    streaks = np.pad(rng.random((4, size // 4)).astype(np.float32), ((1, 1), (0, 0)), mode="wrap")
    streaks = cv2.resize(streaks, (size, size * 6 // 4), interpolation=cv2.INTER_CUBIC)[size // 4 : size // 4 + size]
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    planks = int(rng.integers(3, 7))
    plank_id = np.floor(xx * planks)
    phase = rng.uniform(0, 1, planks).astype(np.float32)[plank_id.astype(int)]
    grain = 0.5 + 0.5 * np.sin(2 * np.pi * (xx * planks * 6 + 0.5 * warp + phase))
    grain = 0.6 * grain**3 + 0.4 * streaks
    dark = np.array([0.45, 0.26, 0.12], np.float32) * rng.uniform(0.8, 1.2)
    light = np.array([0.78, 0.52, 0.30], np.float32) * rng.uniform(0.85, 1.1)
    shade = (rng.uniform(0.85, 1.1, planks).astype(np.float32))[plank_id.astype(int)]
    img = (light + (dark - light) * grain[:, :, None]) * shade[:, :, None]
    seam = (np.abs(xx * planks - np.round(xx * planks)) < 0.012)[:, :, None]
    return np.clip(np.where(seam, img * 0.45, img), 0, 1).astype(np.float32)


def tiles(rng: np.random.Generator, size: int) -> np.ndarray:
    """Square tiles of random colours with grout lines and a little noise."""
    k = int(rng.integers(4, 9))
    cols = rng.uniform(0.25, 0.9, (k, k, 3)).astype(np.float32)
    yy, xx = np.mgrid[0:size, 0:size] * k // size
    img = cols[yy, xx] * (0.85 + 0.3 * fractal_noise(rng, size, 4, 8))[:, :, None]
    fy, fx = (np.mgrid[0:size, 0:size] * k % size) / size
    grout = ((fx < 0.05) | (fy < 0.05))[:, :, None]
    return np.clip(np.where(grout, 0.8, img), 0, 1).astype(np.float32)


def random_surface(rng: np.random.Generator, size: int, photo_weight: float = 0.85,
                   names: tuple[str, ...] = PROBE_PHOTOS) -> np.ndarray:
    """A rich texture for the probe: a crop of one of `names` most of the time, else fine-grained
    procedural noise (high base frequency: smooth clouds would give matchers nothing to hold)."""
    if rng.random() < photo_weight:
        return photo_crop(rng, size, names)
    return palette_noise(rng, size, base=int(rng.integers(8, 16)))


def label_strip(rng: np.random.Generator, size: int, n: int, names: tuple[str, ...] = PROBE_PHOTOS) -> np.ndarray:
    """n photo crops side by side, [size, n*size, 3]: a detailed label to wrap around a cylinder."""
    order = [str(x) for x in rng.permutation(names)]
    return np.concatenate([photo_crop(rng, size, (order[k % len(order)],)) for k in range(n)], axis=1)


def wall_texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """A wall: tinted brick, grass, gravel, cloud noise or tiles."""
    kind = int(rng.integers(0, 5))
    colour = rng.uniform(0.35, 1.0, 3)
    if kind == 0:
        return tinted(rng, "brick", size, np.array([0.75, 0.35, 0.25]) * rng.uniform(0.8, 1.2))
    if kind == 1:
        return tinted(rng, "grass", size, np.array([0.3, 0.6, 0.25]))
    if kind == 2:
        return tinted(rng, "gravel", size, colour)
    if kind == 3:
        return palette_noise(rng, size)
    return tiles(rng, size)


def plain_face(rng: np.random.Generator, size: int, colour: np.ndarray, logo: bool = False) -> np.ndarray:
    """A nearly uniform painted face (faint noise only); with `logo`, one small photo patch near its centre:
    the low-texture probe that leaves a matcher a few tens of points."""
    img = np.ones((size, size, 3), np.float32) * np.asarray(colour, np.float32)[None, None, :]
    img *= (0.97 + 0.06 * fractal_noise(rng, size, 3, 4))[:, :, None]
    if logo:
        side = max(8, int(size * rng.uniform(0.15, 0.25)))
        y0, x0 = (int(rng.integers(size // 3, 2 * size // 3 - side // 2)) for _ in range(2))
        img[y0:y0 + side, x0:x0 + side] = photo_crop(rng, side, PROBE_PHOTOS)
    return np.clip(img, 0, 1).astype(np.float32)


def tablecloth(rng: np.random.Generator, size: int) -> np.ndarray:
    """A gingham tablecloth: one two-colour check repeated across the texture (repetitive on purpose)."""
    k = int(rng.integers(6, 14))
    a, b = rng.uniform(0.2, 0.95, 3), rng.uniform(0.7, 1.0, 3)
    yy, xx = np.mgrid[0:size, 0:size] * (2 * k) // size
    band_x, band_y = (xx % 2 == 0), (yy % 2 == 0)
    mix = (band_x.astype(np.float32) + band_y.astype(np.float32)) / 2
    img = b[None, None, :] * (1 - mix[:, :, None]) + a[None, None, :] * mix[:, :, None]
    return np.clip(img * (0.95 + 0.1 * fractal_noise(rng, size, 3, 16))[:, :, None], 0, 1).astype(np.float32)


def shelves(rng: np.random.Generator, size: int) -> np.ndarray:
    """A wall of shelves holding rows of identical boxes: the same small pattern many times over."""
    rows, per_row = int(rng.integers(3, 6)), int(rng.integers(5, 10))
    box = photo_crop(rng, 64, PHOTOS)
    wood_colour = rng.uniform(0.3, 0.6, 3).astype(np.float32)
    img = np.ones((size, size, 3), np.float32) * wood_colour[None, None, :]
    row_h, col_w = size // rows, size // per_row
    bh, bw = int(row_h * 0.75), int(col_w * 0.8)
    patch = _resize(box, max(bh, bw))[:bh, :bw]
    for r in range(rows):
        y1 = (r + 1) * row_h - int(row_h * 0.08)
        for c in range(per_row):
            x0 = c * col_w + (col_w - bw) // 2
            img[y1 - bh:y1, x0:x0 + bw] = patch
        img[y1:y1 + max(2, row_h // 12)] = wood_colour * 0.5
    return img
