"""Procedural, seeded textures for the scenes, cached as PNG files.

The camera sees surfaces from about 0.3 m to 10 m, at 128 px per metre at 1 m.
TinyRenderer samples textures nearest-neighbour without mipmaps, so detail far
finer than the camera resolves only aliases: textures are drawn at about
DENSITY texels per metre, and every element is at least a few centimetres
wide. Content is multi-scale (patterns of 10 - 40 cm, shapes from 3 cm to
half a metre, paintings and posters of up to a metre) so that a view holds
local features at any distance.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zlib
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from topnav.files import atomic_write_bytes

DENSITY = 100.0  # texels per metre
MAX_TEXELS = 2048  # longest side of a texture
# Cached PNGs are keyed by this file's own source: a changed generator never reuses
# an older texture.
TEXTURE_VERSION = hashlib.sha1(Path(__file__).read_bytes()).hexdigest()[:12]

Image = np.ndarray


def rng_for(*keys: object) -> np.random.Generator:
    """A generator seeded from stable hashes of ``keys`` (ints as they are, the rest via crc32)."""
    words = [k if isinstance(k, int) else zlib.crc32(str(k).encode()) for k in keys]
    return np.random.default_rng(words)


def _color(rng: np.random.Generator, lo: int = 20, hi: int = 235) -> tuple[int, int, int]:
    return tuple(int(c) for c in rng.integers(lo, hi, 3))


def _noise(rng: np.random.Generator, h: int, w: int, cells: int) -> np.ndarray:
    """Smooth noise in [-1, 1] with about ``cells`` blobs along the longer side."""
    gh = max(2, round(cells * h / max(h, w)) + 1)
    gw = max(2, round(cells * w / max(h, w)) + 1)
    small = rng.uniform(-1.0, 1.0, (gh, gw)).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def _shade(img: Image, rng: np.random.Generator, amount: float) -> Image:
    """Large-scale brightness variation (stains, uneven paint)."""
    h, w = img.shape[:2]
    field = 1.0 + amount * _noise(rng, h, w, max(2, max(h, w) // 60))
    return np.clip(img.astype(np.float32) * field[..., None], 0, 255).astype(np.uint8)


def _shapes(img: Image, rng: np.random.Generator, count: int, size_px: tuple[float, float],
            palette: list[tuple[int, int, int]] | None = None) -> None:
    """Scatter filled and outlined shapes of log-uniform size (in place)."""
    h, w = img.shape[:2]
    lo, hi = np.log(size_px[0]), np.log(size_px[1])
    for _ in range(count):
        s = float(np.exp(rng.uniform(lo, hi)))
        cx, cy = int(rng.integers(0, w)), int(rng.integers(0, h))
        col = palette[int(rng.integers(len(palette)))] if palette else _color(rng)
        thick = -1 if rng.random() < 0.6 else max(2, int(s / 6))
        kind = int(rng.integers(6))
        r = max(2, int(s / 2))
        if kind == 0:
            cv2.circle(img, (cx, cy), r, col, thick, cv2.LINE_8)
        elif kind == 1:
            cv2.rectangle(img, (cx - r, cy - r // 2), (cx + r, cy + r // 2), col, thick)
        elif kind == 2:
            pts = rng.integers(-r, r + 1, (3, 2)) + [cx, cy]
            cv2.fillPoly(img, [pts.astype(np.int32)], col)
        elif kind == 3:
            ang = float(rng.uniform(0, 180))
            cv2.ellipse(img, (cx, cy), (r, max(2, r // 3)), ang, 0, 360, col, thick)
        elif kind == 4:
            k = int(rng.integers(5, 8))
            a = np.linspace(0, 2 * np.pi, 2 * k, endpoint=False) + rng.uniform(0, np.pi)
            rad = np.where(np.arange(2 * k) % 2 == 0, r, r * 0.45)
            pts = np.stack([cx + rad * np.cos(a), cy + rad * np.sin(a)], 1)
            cv2.fillPoly(img, [pts.astype(np.int32)], col)
        else:
            text = "".join(chr(int(c)) for c in rng.integers(65, 91, int(rng.integers(1, 4))))
            scale = max(0.4, s / 30.0)
            cv2.putText(img, text, (cx, cy), cv2.FONT_HERSHEY_SIMPLEX, scale, col,
                        max(2, int(scale * 2.5)), cv2.LINE_8)


def _painting(rng: np.random.Generator, h: int, w: int) -> Image:
    """A framed painting or poster: colour fields, shapes, sometimes text."""
    img = np.empty((h, w, 3), np.uint8)
    base = np.array(_color(rng, 30, 220), np.float32)
    other = np.array(_color(rng, 30, 220), np.float32)
    t = 0.5 + 0.5 * _noise(rng, h, w, 4)
    img[:] = np.clip(base * t[..., None] + other * (1 - t[..., None]), 0, 255).astype(np.uint8)
    _shapes(img, rng, max(6, h * w // 180), (3, max(6, min(h, w) / 2.5)))
    if rng.random() < 0.5:
        # Horizon / landscape bands give long straight edges and corners.
        for _ in range(int(rng.integers(2, 5))):
            y = int(rng.integers(0, h))
            cv2.line(img, (0, y), (w, y + int(rng.integers(-h // 4, h // 4 + 1))),
                     _color(rng), int(rng.integers(2, 6)))
    frame = max(3, min(h, w) // 14)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), _color(rng, 10, 120), frame)
    return img


def _paste(dst: Image, src: Image, x: int, y: int) -> None:
    h, w = src.shape[:2]
    H, W = dst.shape[:2]
    x0, y0, x1, y1 = max(0, x), max(0, y), min(W, x + w), min(H, y + h)
    if x1 > x0 and y1 > y0:
        dst[y0:y1, x0:x1] = src[y0 - y:y1 - y, x0 - x:x1 - x]


def _motif_tile(rng: np.random.Generator, size: int) -> Image:
    """One tile of a wallpaper pattern."""
    tile = np.empty((size, size, 3), np.uint8)
    tile[:] = _color(rng, 80, 230)
    fg = _color(rng, 20, 200)
    style = int(rng.integers(4))
    c = size // 2
    if style == 0:  # diamonds
        pts = np.array([[c, 2], [size - 3, c], [c, size - 3], [2, c]], np.int32)
        cv2.polylines(tile, [pts], True, fg, max(2, size // 12))
        cv2.circle(tile, (c, c), max(2, size // 7), _color(rng), -1)
    elif style == 1:  # stripes with dots
        cv2.rectangle(tile, (0, 0), (size // 4, size), fg, -1)
        cv2.circle(tile, (3 * size // 5, c), max(2, size // 6), _color(rng), -1)
    elif style == 2:  # flowers
        for k in range(5):
            a = 2 * np.pi * k / 5
            p = (int(c + size * 0.25 * np.cos(a)), int(c + size * 0.25 * np.sin(a)))
            cv2.circle(tile, p, max(2, size // 9), fg, -1)
        cv2.circle(tile, (c, c), max(2, size // 10), _color(rng), -1)
    else:  # checks with crosses
        cv2.rectangle(tile, (0, 0), (c, c), fg, -1)
        cv2.line(tile, (c, c), (size - 3, size - 3), _color(rng), max(2, size // 12))
        cv2.line(tile, (size - 3, c), (c, size - 3), _color(rng), max(2, size // 12))
    return tile


def _tiled(tile: Image, h: int, w: int, rng: np.random.Generator) -> Image:
    """A square motif tiled over h x w, each tile turned or mirrored at random.

    The layout repeats, the detail does not: a strictly periodic wall let registration
    match a corridor view to the view a few periods (metres) further along with a hundred
    inliers, and the robot then believed it had reached keyframes it had not.
    """
    size = tile.shape[0]
    variants = [np.rot90(t, k) for t in (tile, tile[:, ::-1]) for k in range(4)]
    rows, cols = h // size + 1, w // size + 1
    picks = rng.integers(len(variants), size=(rows, cols))
    img = np.concatenate([np.concatenate([variants[i] for i in row], axis=1)
                          for row in picks], axis=0)
    return np.ascontiguousarray(img[:h, :w])


def wallpaper(rng: np.random.Generator, h: int, w: int, d: float,
              theme: np.random.Generator | None = None) -> Image:
    """Patterned wallpaper, skirting board, paintings and posters, small decorations.

    ``theme`` (when given) draws the pattern, so that walls sharing a theme look alike
    while their paintings differ.
    """
    pattern_rng = theme if theme is not None else rng
    tile = _motif_tile(pattern_rng, max(8, int(pattern_rng.uniform(0.12, 0.3) * d)))
    img = _tiled(tile, h, w, rng)
    img = _shade(img, rng, 0.15)
    # Sparse decorations over the pattern break its repetition at small scale.
    _shapes(img, rng, int(w * h / (d * d) * 6), (0.03 * d, 0.2 * d))
    # The texture's rows run top (v = 0) to bottom; a wall face spans its full height.
    x = int(rng.uniform(0.1, 0.6) * d)
    while x < w - 0.3 * d:
        pw = int(rng.uniform(0.35, 1.2) * d)
        ph = int(rng.uniform(0.3, 1.0) * d)
        y = int(h - rng.uniform(1.1, 2.1) * d - ph / 2)  # centre 1.1 - 2.1 m above the floor
        _paste(img, _painting(rng, ph, pw), x, y)
        x += pw + int(rng.uniform(0.2, 1.0) * d)
    sk = max(3, int(0.1 * d))
    img[h - sk:] = _color(rng, 20, 140)
    _shapes(img[h - sk:], rng, max(1, w // 30), (3, sk))
    return img


def wood(rng: np.random.Generator, h: int, w: int, d: float) -> Image:
    """Planks of varying tone with dark grain lines, seams and knots."""
    img = np.empty((h, w, 3), np.uint8)
    base = np.array(_color(rng, 90, 200), np.float32)
    plank = max(4, int(rng.uniform(0.1, 0.2) * d))
    grain = _noise(rng, h, w, max(4, w // 12))
    xs = np.arange(w)
    for y0 in range(0, h, plank):
        tone = rng.uniform(0.55, 1.3)
        band = slice(y0, min(h, y0 + plank))
        g = grain[band] * 0.25
        img[band] = np.clip(base * tone * (1 + g[..., None]), 0, 255).astype(np.uint8)
        # Wavy grain lines, two texels wide, along the plank.
        for _ in range(int(rng.integers(1, 4))):
            yy = y0 + rng.uniform(0.2, 0.8) * plank
            amp, period = rng.uniform(0.5, 2.5), rng.uniform(0.3, 1.2) * d
            ys = (yy + amp * np.sin(2 * np.pi * xs / period + rng.uniform(0, 6))).astype(int)
            ok = (ys >= y0) & (ys + 1 < min(h, y0 + plank))
            dark = (base * tone * 0.55).astype(np.uint8)
            img[ys[ok], xs[ok]] = dark
            img[ys[ok] + 1, xs[ok]] = dark
        cv2.line(img, (0, y0), (w, y0), (30, 25, 20), 2)
        x = int(rng.uniform(0, 1.0) * d)
        while x < w:  # plank ends
            cv2.line(img, (x, y0), (x, min(h, y0 + plank)), (40, 30, 25), 2)
            x += int(rng.uniform(0.4, 1.2) * d)
    for _ in range(int(w * h / (d * d) * 25)):
        cx, cy = int(rng.integers(0, w)), int(rng.integers(0, h))
        r = int(rng.uniform(0.015, 0.05) * d) + 2
        cv2.ellipse(img, (cx, cy), (r, max(2, r // 2)), 0, 0, 360, (50, 35, 25), -1)
        cv2.ellipse(img, (cx, cy), (r + 2, max(3, r // 2 + 2)), 0, 0, 360, (95, 70, 50), 1)
    _shapes(img, rng, int(w * h / (d * d) * 4), (0.03 * d, 0.1 * d))
    return img


def cabinet(rng: np.random.Generator, h: int, w: int, d: float) -> Image:
    """Furniture wood: planks framed into doors and drawers with handles and fittings."""
    img = wood(rng, h, w, d)
    edge, light = _color(rng, 10, 70), _color(rng, 150, 240)
    metal = _color(rng, 120, 255)
    y = 0
    while y < h:
        ph = int(rng.uniform(0.15, 0.45) * d)
        x = 0
        while x < w:
            pw = int(rng.uniform(0.2, 0.6) * d)
            m = max(2, int(0.02 * d))
            cv2.rectangle(img, (x + m, y + m), (x + pw - m, y + ph - m), edge, 2)
            cv2.rectangle(img, (x + 2 * m, y + 2 * m), (x + pw - 2 * m, y + ph - 2 * m), light, 1)
            hx, hy = x + pw // 2, y + ph // 2
            if rng.random() < 0.5:
                cv2.circle(img, (hx, hy), max(2, int(0.02 * d)), metal, -1)
            else:
                cv2.rectangle(img, (hx - int(0.05 * d), hy - 2), (hx + int(0.05 * d), hy + 2),
                              metal, -1)
            x += pw
        y += ph
    _shapes(img, rng, int(w * h / (d * d) * 6), (0.03 * d, 0.12 * d))
    return img


def tiles(rng: np.random.Generator, h: int, w: int, d: float) -> Image:
    """Ceramic tiles with grout, tone variation and patterned inserts."""
    size = max(6, int(rng.uniform(0.15, 0.35) * d))
    base = np.array(_color(rng, 100, 230), np.float32)
    img = np.empty((h, w, 3), np.uint8)
    for y0 in range(0, h, size):
        for x0 in range(0, w, size):
            c = np.clip(base * rng.uniform(0.75, 1.2, 3), 0, 255)
            img[y0:y0 + size, x0:x0 + size] = c.astype(np.uint8)
            if rng.random() < 0.3:
                sub = img[y0:y0 + size, x0:x0 + size]
                _shapes(sub, rng, 2, (size / 4, size / 1.5))
    img[::size] = 60
    img[:, ::size] = 60
    img[1::size] = 60
    img[:, 1::size] = 60
    return _shade(img, rng, 0.1)


def rug(rng: np.random.Generator, h: int, w: int, d: float) -> Image:
    """A rug or carpet: border bands, medallions and scattered motifs."""
    img = np.empty((h, w, 3), np.uint8)
    img[:] = _color(rng, 40, 200)
    t = _noise(rng, h, w, 6)
    img = np.clip(img.astype(np.float32) * (1 + 0.2 * t[..., None]), 0, 255).astype(np.uint8)
    for k in range(3):
        m = int((0.05 + 0.08 * k) * d)
        cv2.rectangle(img, (m, m), (w - 1 - m, h - 1 - m), _color(rng), max(2, int(0.03 * d)))
    _shapes(img, rng, int(w * h / (d * d) * 40), (0.03 * d, 0.25 * d))
    return img


def fabric(rng: np.random.Generator, h: int, w: int, d: float) -> Image:
    """Upholstery: plaid bands and printed motifs."""
    img = np.empty((h, w, 3), np.uint8)
    img[:] = _color(rng, 60, 220)
    period = max(6, int(rng.uniform(0.1, 0.3) * d))
    col_a, col_b = _color(rng), _color(rng)
    band = max(2, period // 4)
    for x in range(0, w, period):
        img[:, x:x + band] = col_a
    for y in range(period // 2, h, period):
        img[y:y + band] = col_b
    _shapes(img, rng, int(w * h / (d * d) * 30), (0.03 * d, 0.15 * d))
    return _shade(img, rng, 0.15)


def foliage(rng: np.random.Generator, h: int, w: int, d: float) -> Image:
    """Leaves of a plant: many green ellipses over a dark base."""
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (20, 60, 25)
    for _ in range(int(w * h / (d * d) * 200) + 20):
        cx, cy = int(rng.integers(0, w)), int(rng.integers(0, h))
        r = int(rng.uniform(0.02, 0.07) * d) + 2
        g = (int(rng.integers(20, 90)), int(rng.integers(90, 230)), int(rng.integers(20, 110)))
        cv2.ellipse(img, (cx, cy), (r, max(2, r // 3)), float(rng.uniform(0, 180)), 0, 360, g, -1)
    return img


def ceiling(rng: np.random.Generator, h: int, w: int, d: float) -> Image:
    """Ceiling panels with lamps, vents and beams."""
    img = np.empty((h, w, 3), np.uint8)
    img[:] = _color(rng, 170, 240)
    panel = max(8, int(rng.uniform(0.4, 0.8) * d))
    line = _color(rng, 60, 160)
    # Panels of varied size: a regular grid's crossings align any two views of a long room.
    def lines(extent: int) -> list[int]:
        at, out = int(rng.uniform(0, panel)), []
        while at < extent:
            out.append(at)
            at += int(panel * rng.uniform(0.6, 1.5))
        return out

    for x in lines(w):
        img[:, x:x + 3] = line
    for y in lines(h):
        img[y:y + 3] = line
    _shapes(img, rng, int(w * h / (d * d) * 5), (0.05 * d, 0.4 * d))
    return _shade(img, rng, 0.1)


def stone(rng: np.random.Generator, h: int, w: int, d: float,
          theme: np.random.Generator | None = None) -> Image:
    """Castle wall: ashlar blocks below a painted frieze, tapestries and portraits."""
    pattern_rng = theme if theme is not None else rng
    bh = max(6, int(pattern_rng.uniform(0.25, 0.4) * d))
    bw = int(bh * pattern_rng.uniform(1.6, 2.4))
    base = np.array(_color(pattern_rng, 110, 200), np.float32)
    img = np.empty((h, w, 3), np.uint8)
    # Blocks of varied length, as in real ashlar: a regular grid repeats along a wall.
    for y0 in range(0, h, bh):
        x0 = -int(rng.uniform(0, bw))
        while x0 < w:
            length = int(bw * rng.uniform(0.6, 1.5))
            c = np.clip(base * rng.uniform(0.7, 1.2), 0, 255).astype(np.uint8)
            img[y0:y0 + bh, max(0, x0):x0 + length] = c
            cv2.rectangle(img, (x0, y0), (x0 + length, y0 + bh), (70, 65, 60), 2)
            x0 += length
    img = _shade(img, rng, 0.15)
    _shapes(img, rng, int(w * h / (d * d) * 3), (0.03 * d, 0.12 * d))
    # Frieze band of the theme's motif and, under it, portraits spaced along the wall.
    fh = max(6, int(0.4 * d))
    tile = _motif_tile(pattern_rng, fh)
    img[:fh] = _tiled(tile, fh, w, rng)
    x = int(rng.uniform(0.3, 1.0) * d)
    while x < w - 0.8 * d:
        pw = int(rng.uniform(0.7, 1.8) * d)
        ph = int(rng.uniform(0.8, 1.6) * d)
        y = int(h - rng.uniform(1.6, 2.4) * d - ph / 2)
        _paste(img, _painting(rng, ph, pw), x, y)
        x += pw + int(rng.uniform(0.4, 1.5) * d)
    return img


def castle_floor(rng: np.random.Generator, h: int, w: int, d: float) -> Image:
    """The castle's deliberately repetitive floor: a marble checkerboard with inlays.

    Like a real marble floor it repeats in layout but not in detail: each 0.8 m tile
    takes one of four inlay variants and carries its own veins and wear. An exact
    repetition made RANSAC fit whole-tile shifts (0.8 m, 1.6 m) with many inliers.
    """
    size = max(8, int(0.8 * d))
    # Low-contrast checker, high-contrast veins: the checker's corners look alike
    # everywhere (they would align any two views), so they must not dominate.
    a = _color(rng, 150, 220)
    b = tuple(int(v * 0.8) for v in a)
    half, c = size // 2, size // 2
    variants = []
    for _ in range(4):
        tile = np.empty((size, size, 3), np.uint8)
        tile[:] = a
        tile[:half, :half] = b
        tile[half:, half:] = b
        k = float(rng.uniform(0.12, 0.24))
        pts = np.array([[c, size * k], [size * (1 - k), c], [c, size * (1 - k)], [size * k, c]])
        cv2.polylines(tile, [pts.astype(np.int32)], True, _color(rng), max(2, size // 20))
        cv2.circle(tile, (c, c), max(3, int(size * rng.uniform(0.06, 0.16))), _color(rng), -1)
        variants.append(tile)
    rows, cols = -(-h // size), -(-w // size)
    pick = rng.integers(0, len(variants), (rows, cols))
    img = np.concatenate([np.concatenate([variants[i] for i in row], axis=1) for row in pick],
                         axis=0)[:h, :w].copy()
    veins = [tuple(int(v) for v in np.clip(np.array(a) * f, 0, 255)) for f in (0.3, 0.5, 1.3)]
    for _ in range(int(w * h / (d * d) * 14) + 4):
        pts = np.cumsum(rng.normal(0.0, 0.06 * d, (int(rng.integers(4, 10)), 2)), axis=0)
        pts += (rng.integers(0, w), rng.integers(0, h))
        cv2.polylines(img, [pts.astype(np.int32)], False, veins[int(rng.integers(3))],
                      max(1, int(d * 0.012)))
    _shapes(img, rng, int(w * h / (d * d) * 8), (0.04 * d, 0.12 * d), palette=veins)
    return _shade(img, rng, 0.2)


def obstacle(rng: np.random.Generator, h: int, w: int, d: float) -> Image:
    """A box that should stand out: bold stripes and big glyphs."""
    img = np.empty((h, w, 3), np.uint8)
    img[:] = _color(rng, 150, 255)
    band = max(4, int(0.08 * d))
    col = _color(rng, 0, 100)
    for x in range(-h, w, 2 * band):
        cv2.line(img, (x, h), (x + h, 0), col, band)
    _shapes(img, rng, int(w * h / (d * d) * 20) + 4, (0.04 * d, 0.25 * d))
    return img


# Saturated hues, black and white: none of the scenes' walls, woods or stones look like them.
_BOLD = ((225, 20, 25), (250, 205, 0), (20, 50, 215), (0, 160, 60), (225, 0, 155),
         (0, 195, 215), (255, 110, 0), (15, 15, 15), (245, 245, 245))


def change(rng: np.random.Generator, h: int, w: int, d: float) -> Image:
    """A scene change: big concentric-ring targets, a metre apart, over bold diagonal stripes.

    It must look like nothing else in the scenes, so that a view holding it embeds far
    from the mapped keyframes. Of the patterns tried (colour blocks, stripes, checks,
    rings) large rings moved the EfficientNet-Lite0 embedding most. Six distinct colours
    of _BOLD, drawn per texture, so neighbouring rings and stripes always contrast.
    """
    order = rng.permutation(len(_BOLD))
    rings, bg, stripe = [_BOLD[i] for i in order[:4]], _BOLD[order[4]], _BOLD[order[5]]
    img = np.empty((h, w, 3), np.uint8)
    img[:] = bg
    band = max(4, int(0.08 * d))
    for x in range(-h, w + h, 2 * band):
        cv2.line(img, (x, 0), (x + h, h), stripe, band)
    band = max(4, int(rng.uniform(0.08, 0.12) * d))
    step, r0 = int(1.0 * d), int(0.46 * d)
    ox, oy = int(rng.uniform(0, 0.5) * d), int(rng.uniform(0, 0.5) * d)
    for cx in range(ox + r0 // 2, w + r0, step):
        for cy in range(oy + r0 // 2, h + r0, step):
            for k, r in enumerate(range(r0, 0, -band)):
                cv2.circle(img, (cx, cy), r, rings[k % len(rings)], -1)
    return img


def poster(rng: np.random.Generator, h: int, w: int, d: float) -> Image:
    """A poster put up on a day (topnav.sim.days): one painting over the whole texture."""
    return _painting(rng, h, w)


GENERATORS: dict[str, Callable[..., Image]] = {
    "wallpaper": wallpaper,
    "wood": wood,
    "cabinet": cabinet,
    "tiles": tiles,
    "rug": rug,
    "fabric": fabric,
    "foliage": foliage,
    "ceiling": ceiling,
    "stone": stone,
    "castle_floor": castle_floor,
    "obstacle": obstacle,
    "change": change,
    "poster": poster,
}
THEMED = ("wallpaper", "stone")


def texture_shape(width_m: float, height_m: float) -> tuple[int, int, float]:
    """(rows, cols, texels per metre) of a texture covering width_m x height_m."""
    d = min(DENSITY, MAX_TEXELS / max(width_m, height_m))
    return max(8, round(height_m * d)), max(8, round(width_m * d)), d


def make_texture(kind: str, width_m: float, height_m: float, rng: np.random.Generator,
                 theme: np.random.Generator | None = None) -> Image:
    """An RGB uint8 texture of ``kind`` covering width_m x height_m (rows = height)."""
    if kind not in GENERATORS:
        raise ValueError(f"texture kind {kind!r}: expected one of {sorted(GENERATORS)}")
    h, w, d = texture_shape(width_m, height_m)
    gen = GENERATORS[kind]
    img = gen(rng, h, w, d, theme=theme) if kind in THEMED else gen(rng, h, w, d)
    return np.ascontiguousarray(img[:h, :w], dtype=np.uint8)


def cache_dir() -> Path:
    """Where generated texture PNGs live ($TOPNAV_CACHE/textures, else the temp dir)."""
    root = os.environ.get("TOPNAV_CACHE") or os.path.join(tempfile.gettempdir(), "topnav-cache")
    path = Path(root) / "textures"
    path.mkdir(parents=True, exist_ok=True)
    return path


def texture_file(scene: str, seed: int, surface: str, kind: str, width_m: float,
                 height_m: float, theme: str | None = None) -> Path:
    """Path of the PNG for one surface, generating it on first use (atomic write)."""
    key = f"{TEXTURE_VERSION}|{scene}|{seed}|{surface}|{kind}|{width_m:.4f}|{height_m:.4f}|{theme}"
    digest = hashlib.sha1(key.encode()).hexdigest()[:16]
    path = cache_dir() / f"{scene}-{seed}-{surface}-{digest}.png"
    if path.exists():
        return path
    theme_rng = rng_for(seed, scene, "theme", theme) if theme else None
    img = make_texture(kind, width_m, height_m, rng_for(seed, scene, surface), theme_rng)
    ok, png = cv2.imencode(".png", img[..., ::-1])
    if not ok:
        raise OSError(f"could not encode texture {path.name}")
    atomic_write_bytes(path, png.tobytes())
    return path
