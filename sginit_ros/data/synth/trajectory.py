"""The drive: speed and yaw-rate profiles integrated into a drive line.

World frame: X, Y on the ground, Z up. The camera rides the drive line at a
fixed height; the road is laid out around the drive line (layout.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sginit_ros.data.synth.presets import Preset

CAMERA_HEIGHT = 1.65  # metres, as KITTI's camera
SIM_DT = 0.005  # integration step, seconds
LINE_STEP = 0.5  # spacing of the stored drive-line samples, metres
PRE_ROLL = 40.0  # road laid out behind the start, metres
LOOK_AHEAD = 160.0  # road laid out beyond the last frame, metres


@dataclass
class DriveLine:
    """Samples of the drive line every LINE_STEP metres of arc length."""

    s: np.ndarray  # (N,) arc length, 0 at the first frame
    xy: np.ndarray  # (N, 2)
    heading: np.ndarray  # (N,) radians, direction of travel

    def at(self, s_query: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Position and heading at arc length(s), linearly interpolated."""
        s_query = np.asarray(s_query, dtype=np.float64)
        x = np.interp(s_query, self.s, self.xy[:, 0])
        y = np.interp(s_query, self.s, self.xy[:, 1])
        h = np.interp(s_query, self.s, np.unwrap(self.heading))
        return np.stack([x, y], axis=-1), h


@dataclass
class Drive:
    line: DriveLine
    frame_s: np.ndarray  # (F,) arc length of the camera at each frame
    frame_times: np.ndarray  # (F,) seconds
    T_world_cam: np.ndarray  # (F, 4, 4)


def _smooth_targets(rng: np.random.Generator, n: int, lo: float, hi: float, hold: tuple[float, float],
                    rate: float) -> np.ndarray:
    """Piecewise-constant random targets in [lo, hi] followed with a bounded rate."""
    out = np.empty(n)
    value = rng.uniform(lo, hi)
    target = value
    next_change = 0
    for k in range(n):
        if k >= next_change:
            target = rng.uniform(lo, hi)
            next_change = k + int(rng.uniform(*hold) / SIM_DT)
        value += np.clip(target - value, -rate * SIM_DT, rate * SIM_DT)
        out[k] = value
    return out


def _curve_yaw_rates(rng: np.random.Generator, n: int, preset: Preset) -> np.ndarray:
    """Straights and gentle curves, each ramped in and out."""
    lo, hi = np.radians(preset.curve_yaw_rate)
    rates = np.zeros(n)
    k = int(rng.uniform(1.0, 3.0) / SIM_DT)
    while k < n and hi > 0:
        dur = int(rng.uniform(3.0, 6.0) / SIM_DT)
        peak = rng.uniform(lo, hi) * rng.choice([-1.0, 1.0])
        ramp = np.sin(np.linspace(0, np.pi, dur)) ** 2
        end = min(n, k + dur)
        rates[k:end] = peak * ramp[: end - k]
        k = end + int(rng.uniform(2.0, 6.0) / SIM_DT)
    return rates


def _turn_yaw_rates(rng: np.random.Generator, n: int, preset: Preset) -> np.ndarray:
    """90-degree turns at the preset's peak rate; the first one starts at once."""
    peak = np.radians(preset.turn_yaw_rate)
    ramp = 0.3  # seconds to reach the peak rate
    hold = (np.pi / 2) / peak - ramp  # so that the turn totals 90 degrees
    t_ramp = np.linspace(0.0, 1.0, int(ramp / SIM_DT), endpoint=False)
    shape = np.concatenate([t_ramp, np.ones(int(hold / SIM_DT)), t_ramp[::-1]]) * peak
    shape *= (np.pi / 2) / (shape.sum() * SIM_DT)  # exact 90 degrees after discretisation
    rates = np.zeros(n)
    k = int(0.1 / SIM_DT)
    while k < n:
        end = min(n, k + len(shape))
        rates[k:end] = rng.choice([-1.0, 1.0]) * shape[: end - k]
        k = end + int(rng.uniform(2.5, 5.0) / SIM_DT)
    return rates


def make_drive(preset: Preset, frames: int, fps: float, seed: int) -> Drive:
    rng = np.random.default_rng(seed)
    duration = frames / fps
    n = int((duration + LOOK_AHEAD / preset.speed_range[0]) / SIM_DT) + 1
    speed = _smooth_targets(rng, n, *preset.speed_range, hold=(3.0, 6.0), rate=1.5)
    yaw_rate = (_turn_yaw_rates if preset.turns else _curve_yaw_rates)(rng, n, preset)
    heading0 = rng.uniform(-np.pi, np.pi)

    heading = heading0 + np.concatenate([[0.0], np.cumsum(yaw_rate[:-1] * SIM_DT)])
    step = np.stack([np.cos(heading), np.sin(heading)], axis=1) * (speed * SIM_DT)[:, None]
    xy = np.concatenate([np.zeros((1, 2)), np.cumsum(step[:-1], axis=0)])
    s = np.concatenate([[0.0], np.cumsum(speed[:-1] * SIM_DT)])
    t = np.arange(n) * SIM_DT

    # A straight pre-roll so the first frames see road behind and beside them.
    s_pre = np.arange(-PRE_ROLL, 0.0, LINE_STEP)
    d0 = np.array([np.cos(heading0), np.sin(heading0)])
    s_line = np.concatenate([s_pre, np.arange(0.0, s[-1], LINE_STEP)])
    xy_line = np.concatenate([s_pre[:, None] * d0, np.stack([np.interp(s_line[len(s_pre):], s, xy[:, 0]),
                                                             np.interp(s_line[len(s_pre):], s, xy[:, 1])], 1)])
    h_line = np.concatenate([np.full(len(s_pre), heading0), np.interp(s_line[len(s_pre):], s, heading)])
    line = DriveLine(s_line, xy_line, h_line)

    frame_times = np.arange(frames) / fps
    frame_s = np.interp(frame_times, t, s)
    frame_heading = np.interp(frame_times, t, heading)
    frame_xy = np.stack([np.interp(frame_times, t, xy[:, 0]), np.interp(frame_times, t, xy[:, 1])], 1)
    # Small pitch and roll from the suspension: the camera moves in 6 DoF.
    phase = rng.uniform(0, 2 * np.pi, size=2)
    pitch = np.radians(0.4) * np.sin(2 * np.pi * 0.7 * frame_times + phase[0])
    roll = np.radians(0.3) * np.sin(2 * np.pi * 0.5 * frame_times + phase[1])
    bounce = 0.02 * np.sin(2 * np.pi * 1.1 * frame_times + phase[0])
    poses = np.stack([camera_pose(frame_xy[i], CAMERA_HEIGHT + bounce[i], frame_heading[i], pitch[i], roll[i])
                      for i in range(frames)])
    return Drive(line, frame_s, frame_times, poses)


def camera_pose(xy: np.ndarray, height: float, heading: float, pitch: float = 0.0,
                roll: float = 0.0) -> np.ndarray:
    """T_world_cam for a camera looking along `heading` (optical frame: x right, y down, z forward)."""
    forward = np.array([np.cos(heading), np.sin(heading), 0.0])
    left = np.array([-np.sin(heading), np.cos(heading), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    # Pitch (nose up positive) about the left axis, then roll about forward.
    cp, sp = np.cos(pitch), np.sin(pitch)
    forward, up = cp * forward + sp * up, -sp * forward + cp * up
    cr, sr = np.cos(roll), np.sin(roll)
    left, up = cr * left + sr * up, -sr * left + cr * up
    T = np.eye(4)
    T[:3, 0] = -left  # camera x: right
    T[:3, 1] = -up  # camera y: down
    T[:3, 2] = forward
    T[:3, 3] = [xy[0], xy[1], height]
    return T
