"""The initialisation modes (paper Tables I, IV, V) in one table, and the one function that
turns every "auto" configuration value into the value a run uses.

A mode says whether it needs a priors checkpoint, which halves of the priors SGInit uses,
whether the bundle adjustment runs at all, and its own choices for the frontend's auto
values. `resolve_auto` applies them with the runtime's (a batch run, vo_node live, or
vo_node replaying a bag at full speed). No imports of the engine: the config validates
mode names from here."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

BATCH, NODE_LIVE, NODE_REPLAY = "batch", "node_live", "node_replay"  # the runtimes


@dataclass(frozen=True)
class InitMode:
    name: str
    summary: str
    needs_priors: bool
    bundle_adjustment: bool = True  # False: the PoseNet chain alone
    use_depth: bool = False  # SGInit's halves (priors modes with BA)
    use_pose: bool = False
    warmup_only: bool = False
    constant_velocity: bool = False  # DefaultInit's
    # its frontend.motion_filter_preset "auto": the full SG-Init's motion filter starts from the priors'
    # flow, where medium reads large motion best; the others keep ultrafast (docs/CONFIG.md)
    motion_filter_preset: str = "ultrafast"
    scale_anchor_gain: float = 0.0  # its frontend.scale_anchor_gain "auto" (-1): DepthNet to anchor to


INIT_MODES = {m.name: m for m in (
    InitMode("default", "DROID's: constant depth, the last pose", False),
    InitMode("default_cv", "DROID's depth, a constant-velocity pose", False, constant_velocity=True),
    InitMode("sginit", "the priors for every keyframe (DepthNet depth, PoseNet motion)", True, use_depth=True,
             use_pose=True, motion_filter_preset="medium", scale_anchor_gain=0.05),
    InitMode("sginit_warmup_only", "the priors for the warm-up only (the paper's recipe)", True, use_depth=True,
             use_pose=True, warmup_only=True),
    InitMode("depth_only", "DepthNet's depth, DROID's pose", True, use_depth=True),
    InitMode("pose_only", "PoseNet's motion, DROID's depth", True, use_pose=True),
    InitMode("posenet_only", "the PoseNet chain alone, no bundle adjustment", True, bundle_adjustment=False),
)}
MODE_NAMES = tuple(INIT_MODES)


def init_mode(name: str) -> InitMode:
    try:
        return INIT_MODES[name]
    except KeyError:
        raise ValueError(f"unknown init mode {name!r} (available: {', '.join(MODE_NAMES)})") from None


def resolve_frontend(fe, mode: str, runtime: str = BATCH):
    """A copy of FrontendConfig `fe` without auto values, as `mode` runs under `runtime`."""
    m = init_mode(mode)
    changes = {}
    if fe.mapping_schedule == "auto":  # in line (vo_node live: background mapping); pipelined on request
        changes["mapping_schedule"] = "inline"
    if fe.motion_filter_preset == "auto":
        # the mode's, live too: vo_node's tracking thread keeps up at 10 Hz with medium (docs/RESULTS.md)
        changes["motion_filter_preset"] = m.motion_filter_preset
    if fe.scale_anchor_gain < 0:
        changes["scale_anchor_gain"] = m.scale_anchor_gain
    if fe.flow_threads == 0:
        # vo_node: the tracking thread must not wait behind the mapper's flow threads, unless it
        # waits for the mapper anyway
        changes["flow_threads"] = 2 if runtime == BATCH or tracker_waits(fe) else 1
    return dataclasses.replace(fe, **changes) if changes else fe


def tracker_waits(fe) -> bool:
    """Live: whether the tracker waits for the mapper to finish each keyframe before the next
    frame (frontend.max_mapping_lag 0), so that the two never run at once: both may use both cores."""
    return fe.max_mapping_lag == 0


def resolve_auto(cfg, runtime: str = BATCH):
    """A copy of SginitConfig `cfg` with every auto value resolved: the frontend's (above),
    engine_threads (0 = torch's default in batch runs, 1 in vo_node, where the executor and
    other processes share the cores), init.priors_precision (bf16 on a CPU with native
    bf16, else fp32; CUDA fp32) and init.priors_runtime (on a CPU onnxruntime for fp32, openvino for
    bf16; CUDA torch)."""
    from sginit_ros.cpu_info import cpu_has_native_bf16

    init = cfg.init
    if init.priors_precision == "auto":
        native = cfg.device == "cpu" and cpu_has_native_bf16()
        init = dataclasses.replace(init, priors_precision="bf16" if native else "fp32")
    if init.priors_runtime == "auto":
        # on a CPU: ONNX Runtime's fp32 kernels beat torch's, and OpenVINO's bf16 beats torch's native
        # bf16 (and both fp32 runtimes) where the CPU has it (bench/priors_speed.py); CUDA keeps torch
        cpu_runtime = "openvino" if init.priors_precision == "bf16" else "onnxruntime"
        init = dataclasses.replace(init, priors_runtime=cpu_runtime if cfg.device == "cpu" else "torch")
    return dataclasses.replace(
        cfg, frontend=resolve_frontend(cfg.frontend, cfg.init.mode, runtime), init=init,
        engine_threads=cfg.engine_threads or (0 if runtime == BATCH or tracker_waits(cfg.frontend) else 1))


def engine_summary(cfg) -> dict:
    """What a bench JSON names of a resolved config: the init mode, the networks' precision and runtime,
    and the thread counts and schedule the engine runs with."""
    fe = cfg.frontend
    return {"init_mode": cfg.init.mode, "device": cfg.device, "priors_precision": cfg.init.priors_precision,
            "priors_runtime": cfg.init.priors_runtime, "engine_threads": cfg.engine_threads,
            "flow_threads": fe.flow_threads, "motion_filter_preset": fe.motion_filter_preset,
            "mapping_schedule": fe.mapping_schedule}


def engine_summaries(cfg, modes) -> dict[str, dict]:
    """engine_summary per init mode of a run that covers several (`sginit bench`): cfg with each mode,
    resolved as a batch run (the modes' auto settings differ, e.g. the motion filter's preset)."""
    return {m: engine_summary(resolve_auto(dataclasses.replace(cfg, init=dataclasses.replace(cfg.init, mode=m))))
            for m in modes}
