"""A rendered drive: images, ground-truth depth, moving-object masks and poses."""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from sginit_ros.data.synth.layout import build_layout
from sginit_ros.data.synth.presets import Preset, get_preset
from sginit_ros.data.synth.render import Renderer
from sginit_ros.data.synth.trajectory import make_drive
from sginit_ros.geometry.camera import kitti_like_intrinsics


@dataclass
class SynthFrame:
    image: np.ndarray  # HxWx3 uint8 RGB
    depth: np.ndarray  # HxW float32 metres, 0 = no depth
    moving: np.ndarray  # HxW bool


class SyntheticSequence:
    """Deterministic for (preset, frames, seed, size, fps, supersample, noise, exposure)."""

    def __init__(self, preset: str | Preset = "urban", frames: int = 100, seed: int = 0,
                 size: tuple[int, int] = (192, 640), fps: float = 10.0, supersample: int = 2,
                 noise_sigma: float | None = None, exposure_change: float | None = None,
                 render_threads: int = 2):
        self.preset = get_preset(preset) if isinstance(preset, str) else preset
        if frames < 1:
            raise ValueError("frames must be >= 1")
        self.num_frames = int(frames)
        self.seed = int(seed)
        self.size = (int(size[0]), int(size[1]))
        self.fps = float(fps)
        self.supersample = supersample
        self.render_threads = render_threads
        self.noise_sigma = self.preset.noise_sigma if noise_sigma is None else float(noise_sigma)
        self.exposure_change = self.preset.exposure_change if exposure_change is None else float(exposure_change)
        self.K = kitti_like_intrinsics(*self.size)
        self.drive = make_drive(self.preset, self.num_frames, self.fps, self.seed)
        self.stamps_ns = np.round(self.drive.frame_times * 1e9).astype(np.int64)

    def __len__(self) -> int:
        return self.num_frames

    @cached_property
    def layout(self):
        return build_layout(self.drive.line, self.preset, self.seed)

    @cached_property
    def renderer(self) -> Renderer:
        return Renderer(self.layout, self.K, self.size, self.supersample, self.render_threads)

    @cached_property
    def poses(self) -> np.ndarray:
        """T_cam0_cam per frame, KITTI's convention: the first camera is the world."""
        T0_inv = np.linalg.inv(self.drive.T_world_cam[0])
        return np.einsum("ij,njk->nik", T0_inv, self.drive.T_world_cam)

    @property
    def has_moving_objects(self) -> bool:
        return self.preset.moving_vehicles

    def path_length(self) -> float:
        p = self.poses[:, :3, 3]
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())

    def exposure_gain(self, i: int) -> float:
        phase = (self.seed % 97) * 0.37
        return 1.0 + self.exposure_change * np.sin(2 * np.pi * self.drive.frame_times[i] / 6.0 + phase)

    def render(self, i: int) -> SynthFrame:
        if not 0 <= i < self.num_frames:
            raise IndexError(f"frame {i} out of range 0..{self.num_frames - 1}")
        out = self.renderer.render(self.drive.T_world_cam[i], float(self.drive.frame_times[i]),
                                   float(self.drive.frame_s[i]))
        img = np.clip(out.rgb * self.exposure_gain(i), 0, 1) ** (1 / 2.2) * 255.0
        if self.noise_sigma > 0:
            rng = np.random.default_rng((self.seed * 1_000_003 + i) & 0x7FFFFFFF)
            img = img + rng.normal(0.0, self.noise_sigma, img.shape)
        image = np.clip(np.round(img), 0, 255).astype(np.uint8)
        return SynthFrame(image, out.depth, out.moving)
