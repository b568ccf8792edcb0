"""Building the engine a configuration describes, for `sginit run`, the benchmarks and
vo_node alike: its priors (loaded once), its initializer and facade (the modes' table is
sginit_ros/modes.py), and torch's thread count."""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from sginit_ros.data.frame import DataError
from sginit_ros.modes import init_mode, resolve_auto


def load_priors(cfg):
    """The priors checkpoint of cfg.init (resolved precision), or None for modes without priors."""
    if not init_mode(cfg.init.mode).needs_priors:
        return None
    from sginit_ros.priors.api import Priors

    from sginit_ros.priors.shipped import resolve_priors_path

    path = resolve_priors_path(cfg.init.priors_path)
    if not cfg.init.priors_path and not Path(path).is_file():
        raise DataError(f"init mode {cfg.init.mode!r} needs a priors checkpoint and this install has no "
                        f"shipped one at {path}: pass --priors CKPT (config init.priors_path)")
    cfg = resolve_auto(cfg)
    return Priors.from_file(path, cfg.device, cfg.init.priors_precision, cfg.init.priors_runtime)


def set_engine_threads(cfg) -> None:
    """torch's CPU threads for the engine: cfg.engine_threads, or torch's default for 0 (resolve
    the config first: vo_node's auto is 1)."""
    if cfg.engine_threads > 0:
        import torch

        torch.set_num_threads(cfg.engine_threads)


def build_vo(cfg, priors=None, background_mapping: bool = False, keep_retired_depth: bool = True):
    """The Odometry facade cfg describes (auto values resolved as a batch run's unless cfg
    came through modes.resolve_auto already). priors: loaded ones to share (else loaded
    here). background_mapping / keep_retired_depth: the live options (VisualOdometry's)."""
    mode = init_mode(cfg.init.mode)
    cfg = resolve_auto(cfg)  # (a no-op on a resolved config)
    if mode.needs_priors and priors is None:
        priors = load_priors(cfg)
    if not mode.bundle_adjustment:
        from sginit_ros.frontend.posenet_odometry import PoseNetOdometry

        fe = cfg.frontend
        return PoseNetOdometry(priors, (fe.image_height, fe.image_width), fe.crop_center_y)
    from sginit_ros.frontend.initializers import DefaultInit, SGInit
    from sginit_ros.frontend.vo import VisualOdometry

    if mode.needs_priors:
        initializer = SGInit(priors, use_depth=mode.use_depth, use_pose=mode.use_pose, warmup_only=mode.warmup_only)
    else:
        initializer = DefaultInit(constant_velocity=mode.constant_velocity)
    load_ba_kernels()
    return VisualOdometry(cfg.frontend, initializer, background_mapping=background_mapping,
                          keep_retired_depth=keep_retired_depth)


@lru_cache(maxsize=1)
def load_ba_kernels() -> float:
    """The BA core's kernels loaded from numba's cache now, once per process (seconds taken): numba
    loads each at its first call, 0.25 s in all on a 2-core CPU, which would land in the warm-up's
    optimisation, the step that live frames already wait longest for. The update operator's
    kernels (geometry/flow_kernels.py) too."""
    from sginit_ros.backend.ba_kernels import compile_all
    from sginit_ros.geometry.flow_kernels import compile_all as compile_flow_kernels

    return compile_all() + compile_flow_kernels()
