"""The camera's world: a seeded procedural ground-plane texture in world metres.

The ground is the plane ``z = 0`` of the local NED frame (the vehicle flies at negative z).
Its texture is one square 8-bit image that tiles the plane periodically: texel ``(row, col)``
covers the point ``(north, east) = (row * texel_m, col * texel_m)`` (texel centres), rows go
north and columns east, and the pattern repeats every ``period_m = size_texels * texel_m``
in both directions. A mip pyramid (each level half the size of the one before, built with a
periodic Gaussian) lets the renderer sample the texture without aliasing at any height.

Kinds of ground (the paper's cases, section IV-B):

* ``outdoor``: grass (ridged multi-octave noise over soil patches) and stones (shaded
  ellipses with a dark rim), natural texture with plenty of corners;
* ``indoor``: a textured floor (speckled linoleum: low-contrast mottling and flecks);
* poor regions, placed on either kind as rectangles in world metres: ``paving``
  (self-similar square tiles with joints, each tile almost uniform) and ``uniform`` (one
  grey level, only the camera's noise remains).

Everything is drawn from one ``numpy.random.Generator`` seeded by ``WorldConfig.seed``, so
the same config gives the same texture bit for bit. Generation is a one-off cost (about a
second for the default 4096 x 4096 texels); rendering never regenerates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

WORLD_KINDS = ("outdoor", "indoor")
POOR_KINDS = ("paving", "uniform")


@dataclass(frozen=True)
class PoorRegion:
    """A rectangle of poor texture on the ground, in NED metres (north x, east y)."""

    kind: str
    north_min_m: float
    north_max_m: float
    east_min_m: float
    east_max_m: float

    def __post_init__(self) -> None:
        if self.kind not in POOR_KINDS:
            raise ValueError(f"PoorRegion.kind: {self.kind!r} is not one of {POOR_KINDS}")
        if not (self.north_max_m > self.north_min_m and self.east_max_m > self.east_min_m):
            raise ValueError("PoorRegion: max must exceed min on both axes")

    def contains(self, north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
        """Boolean mask of ground points inside the rectangle (no wrapping)."""
        n = np.asarray(north_m)
        e = np.asarray(east_m)
        return (
            (n >= self.north_min_m) & (n <= self.north_max_m)
            & (e >= self.east_min_m) & (e <= self.east_max_m)
        )


@dataclass(frozen=True)
class WorldConfig:
    """What to generate. ``size_texels`` must be a power of two (>= 256)."""

    kind: str = "outdoor"
    seed: int = 0
    texel_m: float = 0.006
    size_texels: int = 4096
    poor_regions: tuple[PoorRegion, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.kind not in WORLD_KINDS:
            raise ValueError(f"WorldConfig.kind: {self.kind!r} is not one of {WORLD_KINDS}")
        n = self.size_texels
        if n < 256 or n & (n - 1):
            raise ValueError(f"WorldConfig.size_texels: {n} is not a power of two >= 256")
        if not self.texel_m > 0.0:
            raise ValueError(f"WorldConfig.texel_m: {self.texel_m} must be positive")

    @property
    def period_m(self) -> float:
        """Side of the texture tile in metres; the ground repeats with this period."""
        return self.size_texels * self.texel_m


@dataclass(frozen=True)
class World:
    """A generated ground: the mip pyramid ``levels`` (uint8, level 0 full resolution)."""

    config: WorldConfig
    levels: tuple[np.ndarray, ...]

    @property
    def texel_m(self) -> float:
        """Size of one level-0 texel in metres."""
        return self.config.texel_m

    def sample(self, north_m: np.ndarray, east_m: np.ndarray, level: int = 0) -> np.ndarray:
        """Nearest-texel grey values (uint8) at ground points, for tests and tools."""
        tex = self.levels[level]
        scale = self.config.texel_m * (2**level)
        r = np.rint(np.asarray(north_m) / scale).astype(np.int64) % tex.shape[0]
        c = np.rint(np.asarray(east_m) / scale).astype(np.int64) % tex.shape[1]
        return tex[r, c]


# ------------------------------------------------------------------------- noise helpers
def _periodic_noise(rng: np.random.Generator, n: int, cells: int) -> np.ndarray:
    """Smooth periodic noise (n, n) float32, ~unit variance, feature size ``n / cells``."""
    g = rng.standard_normal((cells, cells)).astype(np.float32)
    if cells >= n:
        return g
    scale = n // cells
    pad = 2
    gp = np.pad(g, pad, mode="wrap")
    big = np.asarray(
        cv2.resize(gp, ((cells + 2 * pad) * scale,) * 2, interpolation=cv2.INTER_CUBIC),
        np.float32,
    )
    off = pad * scale
    out = big[off:off + n, off:off + n]
    out *= 1.0 / max(float(out[::7, ::7].std()), 1e-6)
    return out


def _cells(n: int, texel_m: float, wavelength_m: float) -> int:
    """Power-of-two number of noise cells across the tile for a feature size in metres."""
    cells = n * texel_m / wavelength_m
    return int(min(n, max(2, 2 ** round(math.log2(max(cells, 2.0))))))


def _wrapped_copies(centres: np.ndarray, radius: np.ndarray, n: int) -> np.ndarray:
    """Indices and offsets so that shapes near a tile edge are drawn on the other side too."""
    offs = []
    for dx in (-n, 0, n):
        for dy in (-n, 0, n):
            c = centres + np.array([dx, dy])
            keep = (
                (c[:, 0] + radius > -2) & (c[:, 0] - radius < n + 2)
                & (c[:, 1] + radius > -2) & (c[:, 1] - radius < n + 2)
            )
            offs.append(np.column_stack([np.nonzero(keep)[0], np.full(keep.sum(), dx),
                                         np.full(keep.sum(), dy)]))
    return np.concatenate(offs)


def _draw_stones(img: np.ndarray, rng: np.random.Generator, cfg: WorldConfig) -> None:
    n = cfg.size_texels
    area_m2 = cfg.period_m**2
    count = int(2.5 * area_m2)
    centres = rng.uniform(0, n, size=(count, 2))
    size_m = np.exp(rng.uniform(math.log(0.02), math.log(0.16), size=count))
    axes = np.maximum(1.5, np.column_stack([size_m, size_m * rng.uniform(0.5, 1.0, count)])
                      / cfg.texel_m)
    angle = rng.uniform(0, 180, count)
    grey = rng.uniform(70, 230, count)
    for i, dx, dy in _wrapped_copies(centres, axes[:, 0] + 3, n):
        cx = int(round((centres[i, 0] + dx) * 16))
        cy = int(round((centres[i, 1] + dy) * 16))
        ax = (int(axes[i, 0] * 16) + 16, int(axes[i, 1] * 16) + 16)
        cv2.ellipse(img, (cx, cy), ax, float(angle[i]), 0, 360, 35, -1, cv2.LINE_AA, 4)
        ax_in = (int(axes[i, 0] * 16), int(axes[i, 1] * 16))
        cv2.ellipse(img, (cx, cy), ax_in, float(angle[i]), 0, 360, float(grey[i]), -1,
                    cv2.LINE_AA, 4)
        hl = (max(16, ax_in[0] // 2), max(16, ax_in[1] // 2))
        off = (int(-ax_in[0] * 0.25), int(-ax_in[1] * 0.25))
        cv2.ellipse(img, (cx + off[0], cy + off[1]), hl, float(angle[i]), 0, 360,
                    float(min(255.0, grey[i] + 25)), -1, cv2.LINE_AA, 4)


def _draw_flecks(img: np.ndarray, rng: np.random.Generator, cfg: WorldConfig) -> None:
    n = cfg.size_texels
    count = int(40 * cfg.period_m**2)
    centres = rng.uniform(0, n, size=(count, 2))
    radius = np.maximum(1.0, rng.uniform(0.004, 0.015, count) / cfg.texel_m)
    grey = np.where(rng.random(count) < 0.5, rng.uniform(40, 90, count),
                    rng.uniform(190, 250, count))
    for i, dx, dy in _wrapped_copies(centres, radius + 2, n):
        c = (int(round((centres[i, 0] + dx) * 16)), int(round((centres[i, 1] + dy) * 16)))
        cv2.circle(img, c, int(radius[i] * 16), float(grey[i]), -1, cv2.LINE_AA, 4)


def _outdoor(rng: np.random.Generator, cfg: WorldConfig) -> np.ndarray:
    n, t = cfg.size_texels, cfg.texel_m
    soil = _periodic_noise(rng, n, _cells(n, t, 1.5))
    soil += 0.5 * _periodic_noise(rng, n, _cells(n, t, 0.4))
    grass_mask = np.asarray(cv2.exp(-2.0 * soil), np.float32)
    grass_mask += 1.0
    grass_mask = np.reciprocal(grass_mask)
    del soil
    blades = np.zeros((n, n), np.float32)
    for wavelength, amp in ((0.10, 0.6), (0.035, 1.0), (0.016, 0.8)):
        octave = _periodic_noise(rng, n, _cells(n, t, wavelength))
        blades += amp * (1.0 - 2.0 * np.abs(octave))
    blades += 0.35 * rng.standard_normal((n, n), dtype=np.float32)
    grain = _periodic_noise(rng, n, _cells(n, t, 0.05))
    grain += 0.7 * _periodic_noise(rng, n, _cells(n, t, 0.015))
    img = 118.0 + grass_mask * (28.0 * blades - 10.0) + (1.0 - grass_mask) * (20.0 * grain + 12.0)
    del blades, grain, grass_mask
    img = np.clip(img, 0, 255).astype(np.uint8)
    _draw_stones(img, rng, cfg)
    return img


def _indoor(rng: np.random.Generator, cfg: WorldConfig) -> np.ndarray:
    n, t = cfg.size_texels, cfg.texel_m
    mottle = _periodic_noise(rng, n, _cells(n, t, 0.6))
    mottle += 0.8 * _periodic_noise(rng, n, _cells(n, t, 0.08))
    mottle += 0.6 * _periodic_noise(rng, n, _cells(n, t, 0.025))
    img = 150.0 + 14.0 * mottle + 5.0 * rng.standard_normal((n, n), dtype=np.float32)
    del mottle
    img = np.clip(img, 0, 255).astype(np.uint8)
    _draw_flecks(img, rng, cfg)
    return img


def _paving_tile(rng: np.random.Generator, cfg: WorldConfig, rows: int, cols: int,
                 r0: int, c0: int) -> np.ndarray:
    """Square paving, 0.30 m tiles with 1 cm joints, aligned to the world grid."""
    t = cfg.texel_m
    north = (np.arange(r0, r0 + rows) * t)[:, None]
    east = (np.arange(c0, c0 + cols) * t)[None, :]
    tile_m, joint_m = 0.30, 0.012
    in_joint = ((north % tile_m) < joint_m) | ((east % tile_m) < joint_m)
    img = 165.0 + 2.0 * rng.standard_normal((rows, cols), dtype=np.float32)
    img = np.where(in_joint, 95.0, img)
    return np.clip(img, 0, 255).astype(np.uint8)


def _apply_poor_regions(img: np.ndarray, rng: np.random.Generator, cfg: WorldConfig) -> None:
    n, t = cfg.size_texels, cfg.texel_m
    for reg in cfg.poor_regions:
        r0 = int(math.floor(reg.north_min_m / t))
        r1 = int(math.ceil(reg.north_max_m / t)) + 1
        c0 = int(math.floor(reg.east_min_m / t))
        c1 = int(math.ceil(reg.east_max_m / t)) + 1
        rows = np.arange(r0, min(r1, r0 + n)) % n
        cols = np.arange(c0, min(c1, c0 + n)) % n
        if reg.kind == "uniform":
            img[np.ix_(rows, cols)] = 128
        else:
            img[np.ix_(rows, cols)] = _paving_tile(rng, cfg, len(rows), len(cols), r0, c0)


def _periodic_pyr_down(img: np.ndarray) -> np.ndarray:
    pad = 8
    p = np.pad(img, pad, mode="wrap")
    down = cv2.pyrDown(p)
    return np.ascontiguousarray(down[pad // 2: pad // 2 + img.shape[0] // 2,
                                     pad // 2: pad // 2 + img.shape[1] // 2])


def make_world(config: WorldConfig) -> World:
    """Generate the ground texture and its mip pyramid (down to 32 x 32 texels)."""
    rng = np.random.default_rng(config.seed)
    img = _outdoor(rng, config) if config.kind == "outdoor" else _indoor(rng, config)
    _apply_poor_regions(img, rng, config)
    levels = [img]
    while levels[-1].shape[0] > 32:
        levels.append(_periodic_pyr_down(levels[-1]))
    for lv in levels:
        lv.setflags(write=False)
    return World(config=config, levels=tuple(levels))
