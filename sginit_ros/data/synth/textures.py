"""Procedural textures: functions of world (or object) position, so every view
of a surface agrees photometrically. Octaves finer than the pixel footprint
fade out, which keeps distant surfaces from aliasing."""
from __future__ import annotations

import numpy as np

def _hash(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray | int, seed: int) -> np.ndarray:
    """Integer lattice -> uniform [0, 1), float32. uint32 arithmetic wraps by design."""
    with np.errstate(over="ignore"):
        h = np.asarray(ix).astype(np.uint32) * np.uint32(374761393)
        h = h + np.asarray(iy).astype(np.uint32) * np.uint32(668265263)
        h = h + np.asarray(iz).astype(np.uint32) * np.uint32(2246822519)
        h = h + np.uint32((seed * 3266489917) & 0xFFFFFFFF)
        h = (h ^ (h >> np.uint32(13))) * np.uint32(1274126177)
        h = h ^ (h >> np.uint32(16))
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / 0x1000000)


def _fade(t: np.ndarray) -> np.ndarray:
    return t * t * (3.0 - 2.0 * t)


def value_noise2(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """Smooth value noise in [0, 1) on a unit lattice."""
    fx, fy = np.floor(x), np.floor(y)
    tx, ty = _fade((x - fx).astype(np.float32)), _fade((y - fy).astype(np.float32))
    ix, iy = fx.astype(np.int32), fy.astype(np.int32)
    a = _hash(ix, iy, 0, seed)
    b = _hash(ix + 1, iy, 0, seed)
    c = _hash(ix, iy + 1, 0, seed)
    d = _hash(ix + 1, iy + 1, 0, seed)
    return (a + (b - a) * tx) + ((c + (d - c) * tx) - (a + (b - a) * tx)) * ty


def value_noise3(x: np.ndarray, y: np.ndarray, z: np.ndarray, seed: int) -> np.ndarray:
    fx, fy, fz = np.floor(x), np.floor(y), np.floor(z)
    tx, ty, tz = (_fade((v - f).astype(np.float32)) for v, f in ((x, fx), (y, fy), (z, fz)))
    ix, iy, iz = fx.astype(np.int32), fy.astype(np.int32), fz.astype(np.int32)

    def plane(k):
        a = _hash(ix, iy, iz + k, seed)
        b = _hash(ix + 1, iy, iz + k, seed)
        c = _hash(ix, iy + 1, iz + k, seed)
        d = _hash(ix + 1, iy + 1, iz + k, seed)
        ab = a + (b - a) * tx
        return ab + ((c + (d - c) * tx) - ab) * ty

    p0 = plane(0)
    return p0 + (plane(1) - p0) * tz


def _fbm(noise, coords, freq: float, octaves: int, seed: int, seed_step: int, footprint) -> np.ndarray:
    """Sum of octaves of `noise(*coords_scaled, seed)`, zero mean, roughly in [-0.5, 0.5]."""
    total = np.zeros(np.shape(coords[0]), dtype=np.float32)
    amp, norm = 0.5, 0.0
    for o in range(octaves):
        f = freq * (2.0 ** o)
        n = noise(*(c * f for c in coords), seed + seed_step * o) - 0.5
        if footprint is not None:  # fade octaves finer than the pixel footprint (metres per pixel)
            n = n * np.clip(1.5 - 2.0 * f * footprint, 0.0, 1.0)
        total += amp * n
        norm += amp
        amp *= 0.55
    return total / norm


def fbm2(x, y, freq: float, octaves: int, seed: int, footprint=None) -> np.ndarray:
    return _fbm(value_noise2, (x, y), freq, octaves, seed, 101, footprint)


def fbm3(x, y, z, freq: float, octaves: int, seed: int, footprint=None) -> np.ndarray:
    return _fbm(value_noise3, (x, y, z), freq, octaves, seed, 131, footprint)


def band(value: np.ndarray, center: float, half_width: float, soft: np.ndarray | float) -> np.ndarray:
    """Anti-aliased indicator of |value - center| < half_width, edge softness `soft`."""
    return np.clip((half_width - np.abs(value - center)) / np.maximum(soft, 1e-4) + 0.5, 0.0, 1.0)


def periodic_box(value: np.ndarray, period: float, duty: float, soft: np.ndarray | float) -> np.ndarray:
    """1 inside the first `duty` fraction of every period, anti-aliased."""
    phase = np.mod(value, period)
    on = duty * period
    edge = np.minimum(phase, on - phase)  # >0 inside
    inside = np.where(phase < on, edge, -np.minimum(phase - on, period - phase))
    return np.clip(inside / np.maximum(soft, 1e-4) + 0.5, 0.0, 1.0)
