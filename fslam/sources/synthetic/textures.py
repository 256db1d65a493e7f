"""Seeded, tileable procedural textures (numpy + OpenCV) and their mip pyramid.

Every texture is periodic (it tiles without seams) and is a pure function of its :class:`Material`, so a
scene dict alone reproduces the rendered images byte for byte. Families with corners and contrast (tiles,
parquet, posters, wallpaper, wood knots) give an ORB tracker something to follow; ``plain`` is the
deliberately texture-poor surface.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import cv2
import numpy as np

from fslam.sources.synthetic.errors import SyntheticError
from fslam.sources.synthetic.geometry import Material, TextureKind

__all__ = ["TextureBank", "make_texture"]


def _noise(rng: np.random.Generator, n: int, beta: float) -> np.ndarray:
    """Periodic 1/f^beta noise with zero mean and unit standard deviation."""
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.fftfreq(n)[None, :]
    f2 = fx * fx + fy * fy
    f2[0, 0] = 1.0
    amp = f2 ** (-beta / 2)
    amp[0, 0] = 0.0
    spec = (rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))) * amp
    out = np.real(np.fft.ifft2(spec))
    return (out - out.mean()) / (out.std() + 1e-12)


def _base(rgb: tuple[int, int, int], n: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(rgb, dtype=np.float32), (n, n, 3)).copy()


def _jitter(rgb: np.ndarray, rng: np.random.Generator, amount: float) -> np.ndarray:
    return np.clip(rgb * (1 + amount * rng.uniform(-1, 1, size=3)), 0, 255)


def _plain(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    img = _base(m.rgb, n)
    return img * (1 + 0.012 * _noise(rng, n, 2.5))[..., None]


def _plastic(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    img = _base(m.rgb, n)
    return img * (1 + 0.04 * _noise(rng, n, 1.5))[..., None]


def _streaks(rng: np.random.Generator, n: int) -> np.ndarray:
    """Periodic noise stretched along x (wood fibres)."""
    base = rng.standard_normal((n, n)).astype(np.float32)
    tiled = np.tile(base, (1, 3))
    out = cv2.blur(tiled, (n // 3, 1))[:, n : 2 * n]
    return (out - out.mean()) / (out.std() + 1e-6)


def _wood(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    y, x = np.mgrid[0:n, 0:n].astype(np.float32) / n
    warp = 0.03 * _noise(rng, n, 2.8)
    freq = int(rng.integers(10, 18))
    rings = np.sin(2 * np.pi * (freq * (y + warp) + 0.5 * np.sin(2 * np.pi * x)))
    grain = 0.07 * np.sign(rings) * np.abs(rings) ** 0.5 + 0.07 * _streaks(rng, n)
    img = _base(m.rgb, n) * (1 + grain)[..., None]
    for _ in range(int(rng.integers(1, 4))):
        cx, cy = rng.uniform(0, n, size=2)
        ax, ay = rng.uniform(n * 0.03, n * 0.06), rng.uniform(n * 0.015, n * 0.03)
        for ox in (-n, 0, n):
            for oy in (-n, 0, n):
                d = ((x * n - cx - ox) / ax) ** 2 + ((y * n - cy - oy) / ay) ** 2
                img *= (1 - 0.5 * np.exp(-d))[..., None]
    return img


def _front(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    """A painted shaker-style front: flat colour with a bevelled inset panel (four strong corners)."""
    img = np.ascontiguousarray(_base(m.rgb, n) * (1 + 0.015 * _noise(rng, n, 2.0))[..., None])
    a, b = n // 9, n - 1 - n // 9
    w = max(1, n // 48)
    dark = (np.asarray(m.rgb, np.float32) * 0.6).tolist()
    light = np.clip(np.asarray(m.rgb, np.float32) * 1.15 + 10, 0, 255).tolist()
    cv2.line(img, (a, a), (b, a), dark, w)
    cv2.line(img, (a, a), (a, b), dark, w)
    cv2.line(img, (a, b), (b, b), light, w)
    cv2.line(img, (b, a), (b, b), light, w)
    return img


def _tiles(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    k = 4
    cell = n // k
    img = np.empty((n, n, 3), dtype=np.float32)
    base = np.asarray(m.rgb, dtype=np.float32)
    for i in range(k):
        for j in range(k):
            img[i * cell : (i + 1) * cell, j * cell : (j + 1) * cell] = base * (1 + 0.1 * rng.uniform(-1, 1))
    img *= (1 + 0.03 * _noise(rng, n, 1.0))[..., None]
    grout = max(2, n // 64)
    grout_rgb = base * 0.45 + 60
    for i in range(k):
        img[i * cell : i * cell + grout, :] = grout_rgb
        img[:, i * cell : i * cell + grout] = grout_rgb
    return img


def _parquet(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    rows = 6
    h = n // rows
    img = np.empty((n, n, 3), dtype=np.float32)
    base = np.asarray(m.rgb, dtype=np.float32)
    grain = 0.05 * _noise(rng, n, 1.0)
    for r in range(rows):
        cuts = np.sort(rng.integers(0, n, size=2))
        start = 0
        for c in [*cuts.tolist(), n]:
            img[r * h : (r + 1) * h, start:c] = base * (1 + 0.13 * rng.uniform(-1, 1))
            start = c
        off = int(rng.integers(0, n))
        img[r * h : (r + 1) * h] = np.roll(img[r * h : (r + 1) * h], off, axis=1)
        img[r * h, :] *= 0.55
        for c in cuts.tolist():
            img[r * h : (r + 1) * h, (c + off) % n] *= 0.55
    return img * (1 + grain)[..., None]


def _poster(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    img = np.ascontiguousarray(_base(m.rgb, n))
    margin = n // 16
    for _ in range(int(rng.integers(5, 9))):
        colour = rng.integers(20, 236, size=3).astype(np.float64).tolist()
        kind = rng.integers(0, 3)
        x0, y0 = rng.integers(margin, n - 2 * margin, size=2)
        w, h = rng.integers(n // 8, n // 2, size=2)
        if kind == 0:
            cv2.rectangle(
                img,
                (int(x0), int(y0)),
                (int(min(x0 + w, n - margin)), int(min(y0 + h, n - margin))),
                colour,
                -1,
            )
        elif kind == 1:
            r = int(min(w, h) // 2)
            cv2.circle(img, (int(x0 + r), int(y0 + r)), r, colour, -1)
        else:
            pts = rng.integers(margin, n - margin, size=(3, 2)).astype(np.int32)
            cv2.fillConvexPoly(img, pts, colour)
    for line in range(int(rng.integers(2, 5))):
        y = n - margin - 4 - line * max(3, n // 24)
        x1 = int(rng.integers(n // 3, n - margin))
        cv2.rectangle(img, (margin, y), (x1, y + max(1, n // 64)), (30.0, 30.0, 30.0), -1)
    cv2.rectangle(img, (0, 0), (n - 1, n - 1), (245.0, 245.0, 245.0), max(1, n // 40))
    return img


def _wallpaper(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    img = np.ascontiguousarray(_base(m.rgb, n))
    k = 4
    cell = n // k
    motif = _jitter(np.asarray(m.rgb, dtype=np.float32), rng, 0.0) * 0.7
    for i in range(k):
        for j in range(k):
            cx = j * cell + cell // 2 + (cell // 2 if i % 2 else 0)
            cy = i * cell + cell // 2
            r = cell // 4
            pts = np.array([[cx, cy - r], [cx + r, cy], [cx, cy + r], [cx - r, cy]], dtype=np.int32) % n
            if np.ptp(pts[:, 0]) > 2 * r or np.ptp(pts[:, 1]) > 2 * r:
                continue
            cv2.fillConvexPoly(img, pts, motif.tolist())
    return img * (1 + 0.02 * _noise(rng, n, 1.5))[..., None]


def _metal(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    streak = rng.standard_normal((n, 1)).astype(np.float32)
    streak = cv2.GaussianBlur(np.tile(streak, (1, 8)), (1, 3), 0)[:, :1]
    img = _base(m.rgb, n) * (1 + 0.05 * streak)[..., None]
    return img * (1 + 0.02 * _noise(rng, n, 1.0))[..., None]


def _fabric(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    y, x = np.mgrid[0:n, 0:n]
    weave = ((x // 2 + y // 2) % 2).astype(np.float32) - 0.5
    img = _base(m.rgb, n) * (1 + 0.06 * weave + 0.08 * _noise(rng, n, 2.0))[..., None]
    return img


def _marble(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    y, x = np.mgrid[0:n, 0:n].astype(np.float32) / n
    vein = np.abs(np.sin(2 * np.pi * (2 * x + y) + 3.0 * _noise(rng, n, 2.2)))
    dark = (1 - vein) ** 8
    return _base(m.rgb, n) * (1 - 0.35 * dark + 0.03 * _noise(rng, n, 1.0))[..., None]


def _screen(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    img = _poster(Material(TextureKind.POSTER, (40, 60, 90), m.seed), rng, n) * 0.35
    bezel = max(2, n // 20)
    img[:bezel] = img[-bezel:] = 12
    img[:, :bezel] = img[:, -bezel:] = 12
    return img


def _burners(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    img = np.ascontiguousarray(_base(m.rgb, n) * (1 + 0.03 * _noise(rng, n, 1.5))[..., None])
    for cx, cy, r in ((0.28, 0.3, 0.17), (0.72, 0.3, 0.13), (0.28, 0.72, 0.13), (0.72, 0.72, 0.17)):
        c = (int(cx * n), int(cy * n))
        cv2.circle(img, c, int(r * n), (150.0, 150.0, 150.0), max(1, n // 48))
        cv2.circle(img, c, int(r * n * 0.55), (110.0, 110.0, 110.0), max(1, n // 64))
    return img


def _glass(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    img = np.ascontiguousarray(_base(m.rgb, n))
    y = np.linspace(0, 1, n, dtype=np.float32)[:, None]
    inner = np.asarray(m.rgb, dtype=np.float32) * 0.3
    lo, hi = n // 8, n - n // 8
    img[lo:hi, lo:hi] = inner * (1 + 0.4 * (1 - y[lo:hi]))[..., None] + 10
    return img


def _window(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    y = np.linspace(0, 1, n, dtype=np.float32)[:, None, None]
    sky = np.array([205, 225, 245], np.float32) * (1 - 0.25 * y)
    img = np.ascontiguousarray(np.broadcast_to(sky, (n, n, 3)).copy())
    horizon = int(n * rng.uniform(0.55, 0.7))
    for _ in range(int(rng.integers(4, 8))):
        x0, w = int(rng.integers(0, n)), int(rng.integers(n // 10, n // 4))
        h = int(rng.integers(n // 10, n // 3))
        colour = rng.integers(90, 170, size=3).astype(np.float64).tolist()
        cv2.rectangle(img, (x0, horizon - h), (min(x0 + w, n - 1), n - 1), colour, -1)
    ground = _noise(rng, n, 1.5)[horizon + n // 6 :]
    img[horizon + n // 6 :] = np.array([90, 120, 80], np.float32) * (1 + 0.1 * ground)[..., None]
    frame = np.asarray(m.rgb, dtype=np.float32)
    b = max(2, n // 16)
    img[:b] = img[-b:] = frame
    img[:, :b] = img[:, -b:] = frame
    img[n // 2 - b // 2 : n // 2 + b // 2] = frame
    img[:, n // 2 - b // 2 : n // 2 + b // 2] = frame
    return img


def _panel(m: Material, rng: np.random.Generator, n: int) -> np.ndarray:
    """A control panel: a green display at the top of the left third (the viewer's left), a bezel."""
    img = np.ascontiguousarray(_base(m.rgb, n) * (1 + 0.03 * _noise(rng, n, 1.5))[..., None])
    cv2.rectangle(img, (n // 24, n // 10), (int(n * 0.28), n // 4), (20.0, 70.0, 35.0), -1)
    cv2.rectangle(img, (0, 0), (n - 1, n - 1), (35.0, 35.0, 38.0), max(1, n // 40))
    return img


_MAKERS: dict[TextureKind, Callable[[Material, np.random.Generator, int], np.ndarray]] = {
    TextureKind.PLAIN: _plain,
    TextureKind.PLASTIC: _plastic,
    TextureKind.WOOD: _wood,
    TextureKind.TILES: _tiles,
    TextureKind.PARQUET: _parquet,
    TextureKind.POSTER: _poster,
    TextureKind.WALLPAPER: _wallpaper,
    TextureKind.METAL: _metal,
    TextureKind.FABRIC: _fabric,
    TextureKind.MARBLE: _marble,
    TextureKind.SCREEN: _screen,
    TextureKind.BURNERS: _burners,
    TextureKind.GLASS: _glass,
    TextureKind.WINDOW: _window,
    TextureKind.PANEL: _panel,
    TextureKind.FRONT: _front,
}


def make_texture(material: Material, size: int = 128) -> np.ndarray:
    """The (size, size, 3) uint8 texture of a material (tileable; rows run along the face's t axis)."""
    if size < 16 or size & (size - 1):
        raise SyntheticError(f"texture size must be a power of two >= 16, got {size}")
    rng = np.random.default_rng([material.seed, 7])
    img = _MAKERS[material.kind](material, rng, size)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


class TextureBank:
    """All textures of a scene with a box-filtered mip pyramid, stored for one-gather lookups.

    Attributes:
        size: Texture side in texels (a power of two).
        levels: Number of pyramid levels; level ``l`` is blurred to a footprint of ``2**l`` texels and
            kept at full size so a lookup needs only one index computation.
        atlas: (levels, materials, size, size, 3) uint8.
        texels_per_m: (materials, 2) texels per metre along s and t.
    """

    def __init__(self, materials: Sequence[Material], size: int = 128, levels: int = 4) -> None:
        if levels < 1:
            raise SyntheticError(f"texture levels must be >= 1, got {levels}")
        self.size = size
        self.levels = levels
        base = [make_texture(m, size) for m in materials] or [np.zeros((size, size, 3), np.uint8)]
        atlas = np.empty((levels, len(base), size, size, 3), dtype=np.uint8)
        for i, tex in enumerate(base):
            atlas[0, i] = tex
            for lvl in range(1, levels):
                k = 2**lvl
                tiled = np.tile(tex, (3, 3, 1)).astype(np.float32)
                blurred = cv2.blur(tiled, (k, k))[size : 2 * size, size : 2 * size]
                atlas[lvl, i] = np.clip(np.rint(blurred), 0, 255).astype(np.uint8)
        self.atlas = atlas
        self.flat = atlas.reshape(-1, 3)
        self.texels_per_m = np.array(
            [[size / m.tile_m[0], size / m.tile_m[1]] for m in materials] or [[1.0, 1.0]], dtype=np.float64
        )

    def sample(
        self, material: int, s_m: np.ndarray, t_m: np.ndarray, level: np.ndarray | int = 0
    ) -> np.ndarray:
        """Colours (n, 3) uint8 of one material at face coordinates in metres (nearest texel)."""
        tpm = self.texels_per_m[material]
        si = np.floor(np.asarray(s_m) * tpm[0]).astype(np.int64) & (self.size - 1)
        ti = np.floor(np.asarray(t_m) * tpm[1]).astype(np.int64) & (self.size - 1)
        idx = ((np.asarray(level) * self.atlas.shape[1] + material) * self.size + ti) * self.size + si
        return self.flat[idx]
