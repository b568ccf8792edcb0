"""Initial values for new keyframes. `DefaultInit` is DROID-SLAM's default:
constant inverse depth during warm-up (the median of recent keyframes after
it) and the last keyframe's pose. `SGInit` takes them from the priors
(paper III-B): DepthNet's inverse depth and PoseNet's motion since the
previous keyframe, for the warm-up (Eq. 6, b = 0) and, unless warmup_only,
for every later keyframe."""
from __future__ import annotations

from dataclasses import dataclass
import numpy as np
import torch

from sginit_ros.geometry.projective import induced_flow
from sginit_ros.modes import INIT_MODES

# How many recent keyframes tie the priors' scale to the map's.
SCALE_WINDOW = 6


@dataclass
class KeyframeInit:
    G: torch.Tensor  # world->camera 4x4 float64
    disp: torch.Tensor  # (h, w) initial inverse depth, in the map's scale
    prior_disp: torch.Tensor | None = None  # DepthNet's own inverse depth (priors' scale), when it gave one
    prior_step: float | None = None  # length of PoseNet's translation from the previous keyframe (priors' scale)
    depth_input: torch.Tensor | None = None  # DepthNet's input when its run was deferred (SGInit.depth_prior)


class Initializer:
    """Initial values for new keyframes. The frontend asks an initializer only through these
    members; the defaults are DROID's: no pose of its own, no flow guesses, depth in line."""

    provides_pose = False  # its pose stands (else the frontend may start from a two-view estimate)
    induces_edge_flow = False  # a new edge's first DIS starts from the flow its pose and depth induce
    defers_depth = False  # keyframe(defer_depth=True) can leave the depth network for depth_prior()

    @property
    def mode(self) -> str:
        """Its name in sginit_ros.modes (the frontend resolves its auto settings by it)."""
        return "default"

    def reset(self) -> None:
        """Forget everything (a new recording or camera)."""

    def observe(self, image: np.ndarray) -> None:
        """Every input frame, before the frontend decides on it."""

    def flow_guess(self, last, history: list, K_ba: torch.Tensor) -> np.ndarray | None:
        """A BA-grid flow from keyframe `last` to the newest frame, a start for the motion filter."""
        return None

    def depth_prior(self, x, history: list, shape) -> tuple[torch.Tensor, torch.Tensor]:
        """The deferred depth of a keyframe (only where defers_depth)."""
        raise NotImplementedError

    def keyframe(self, image, history: list, shape: tuple[int, int], initialized: bool,
                 defer_depth: bool = False) -> KeyframeInit:
        """Initial values for a new keyframe. history: the active keyframes, oldest first
        (each has .G, .disp, .prior_disp and .prior_step)."""
        raise NotImplementedError


class DefaultInit(Initializer):
    def __init__(self, constant_velocity: bool = False):
        self.constant_velocity = constant_velocity

    @property
    def mode(self) -> str:
        return "default_cv" if self.constant_velocity else "default"

    @property
    def provides_pose(self) -> bool:
        """A constant-velocity pose stands; otherwise the two-view estimate replaces the last pose
        (it continues the last step just as constant velocity would)."""
        return self.constant_velocity

    def keyframe(self, image, history, shape, initialized, defer_depth: bool = False) -> KeyframeInit:
        if not history:
            return KeyframeInit(torch.eye(4, dtype=torch.float64), torch.ones(shape, dtype=torch.float64))
        last = history[-1]
        G = last.G.clone()
        if self.constant_velocity and len(history) >= 2:
            # Constant velocity: repeat the last relative motion.
            prev = history[-2]
            G = last.G @ torch.linalg.inv(prev.G) @ last.G
        if initialized:
            recent = torch.stack([k.disp for k in history[-3:]])
            disp = torch.full(shape, float(recent.median()), dtype=torch.float64)
        else:
            disp = torch.ones(shape, dtype=torch.float64)
        return KeyframeInit(G, disp)


def depth_scale(history: list) -> float:
    """Map inverse depth per unit of the priors' inverse depth, over recent keyframes
    (1 until the BA has moved the map away from the priors)."""
    ratios = [float(torch.median(k.disp / k.prior_disp)) for k in history[-SCALE_WINDOW:]
              if getattr(k, "prior_disp", None) is not None]
    return float(np.median(ratios)) if ratios else 1.0


def translation_scale(history: list) -> float:
    """Map translation per unit of PoseNet's translation: the refined step between
    consecutive keyframes over the step PoseNet gave when each was added."""
    ratios = []
    recent = history[-SCALE_WINDOW - 1:]
    for prev, kf in zip(recent[:-1], recent[1:]):
        step = getattr(kf, "prior_step", None)
        if step is not None and step > 1e-9:
            refined = float(torch.linalg.norm((kf.G @ torch.linalg.inv(prev.G))[:3, 3]))
            ratios.append(refined / step)
    return float(np.median(ratios)) if ratios else 1.0


class SGInit(Initializer):
    """Priors-based initial values. PoseNet runs on every frame (observe) and its
    relative poses are chained since the last keyframe: it is trained on consecutive
    frames and under-reads longer gaps. Both priors are rescaled to the map over the
    recent keyframes, so the map keeps one scale as the BA refines it. With
    use_depth=False or use_pose=False one half comes from DefaultInit (the paper's
    depth-only / pose-only ablations)."""

    def __init__(self, priors, use_depth: bool = True, use_pose: bool = True, warmup_only: bool = False):
        self.priors = priors
        self.use_depth, self.use_pose, self.warmup_only = use_depth, use_pose, warmup_only
        self.fallback = DefaultInit()
        self.reset()

    def reset(self) -> None:
        self._prev = None  # the previous frame, prepared for the networks
        self._image = None  # the newest frame (colour, working resolution)
        self._since_kf = torch.eye(4, dtype=torch.float64)  # T_kf_cur from PoseNet, priors' scale

    @property
    def provides_pose(self) -> bool:
        return self.use_pose

    @property
    def mode(self) -> str:
        for m in INIT_MODES.values():
            if m.needs_priors and m.bundle_adjustment and (m.use_depth, m.use_pose, m.warmup_only) == (
                    self.use_depth, self.use_pose, self.warmup_only):
                return m.name
        raise ValueError("SGInit needs the depth prior, the pose prior or both")

    @property
    def induces_edge_flow(self) -> bool:
        """A new edge's first DIS starts from the flow PoseNet's pose and the depth induce (paper III-B)."""
        return self.use_pose

    def observe(self, image: np.ndarray) -> None:
        self._image = image
        if not self.use_pose:
            return
        x = self.priors.prepare(image)
        if self._prev is not None:
            self._since_kf = self._since_kf @ self.priors.relative_pose(self._prev, x)[0].cpu()
        self._prev = x

    def _uses_priors(self, initialized: bool) -> bool:
        return not (self.warmup_only and initialized)

    def _pose_now(self, last, history) -> tuple[torch.Tensor, float]:
        """G (world->camera) of the newest frame from PoseNet's motion since keyframe
        `last`, in the map's scale, and the raw step length."""
        T = self._since_kf.clone()
        step = float(torch.linalg.norm(T[:3, 3]))
        T[:3, 3] *= translation_scale(history)
        return torch.linalg.inv(T) @ last.G, step

    def flow_guess(self, last, history, K_ba: torch.Tensor):
        """BA-grid flow from keyframe `last` to the newest frame that PoseNet's motion and
        the keyframe's depth induce (a start for the motion filter's DIS), or None."""
        if not self.use_pose or self._prev is None:
            return None
        G_new, _ = self._pose_now(last, history)
        flow = induced_flow(last.G[None], G_new[None], last.disp[None], K_ba)[0]
        return flow.numpy().astype("float32")

    @property
    def defers_depth(self) -> bool:
        """Whether keyframe(defer_depth=True) can leave DepthNet for later (depth_prior)."""
        return self.use_depth

    def depth_prior(self, x, history: list, shape) -> tuple[torch.Tensor, torch.Tensor]:
        """DepthNet's inverse depth of a keyframe (priors' scale) and the same in the map's
        scale over `history`, the keyframes before it."""
        raw = self.priors.inv_depth(x, size=shape)[0, 0].double().cpu()
        return raw, raw * depth_scale(history)

    def keyframe(self, image, history, shape, initialized, defer_depth: bool = False) -> KeyframeInit:
        """defer_depth: return DepthNet's input instead of running it (the caller runs
        depth_prior later, e.g. on a mapping thread); disp is then DefaultInit's."""
        init = self.fallback.keyframe(image, history, shape, initialized)
        if self._uses_priors(initialized):
            if self.use_depth:
                # (with PoseNet, observe() prepared this frame already: the same input for DepthNet)
                x = self._prev if self.use_pose and self._prev is not None else \
                    self.priors.prepare(self._image if self._image is not None else image)
                if defer_depth:
                    init.depth_input = x
                else:
                    init.prior_disp, init.disp = self.depth_prior(x, history, shape)
            if self.use_pose and history and self._prev is not None:
                init.G, init.prior_step = self._pose_now(history[-1], history)
        self._since_kf = torch.eye(4, dtype=torch.float64)  # this frame is the new reference
        return init
