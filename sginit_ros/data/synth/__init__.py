"""A synthetic driving world rendered by ray casting, with exact ground truth.

presets.py (what a drive looks like) -> trajectory.py (the drive line and camera
poses) -> layout.py (facades, poles, trees, cars along the road) -> render.py
(ray casting + shading from textures.py) -> sequence.py (frames with depth,
masks and poses).
"""
from sginit_ros.data.synth.presets import PRESETS, Preset, get_preset
from sginit_ros.data.synth.sequence import SyntheticSequence

__all__ = ["PRESETS", "Preset", "SyntheticSequence", "get_preset"]
