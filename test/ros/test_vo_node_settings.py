"""vo_node's runtime and the values it resolves for the frontend's auto settings (no DDS needed)."""
import pytest

from sginit_ros.config import SginitConfig, from_flat
from sginit_ros.engine import build_vo
from sginit_ros.modes import resolve_auto
from sginit_ros.priors.api import Priors
from sginit_ros.priors.checkpoint import PriorsMeta, new_checkpoint
from sginit_ros.ros.vo_node import node_runtime


def _cfg(**flat):
    return from_flat({"init.mode": "sginit", "frontend.image_height": 96, "frontend.image_width": 320, **flat},
                     base=SginitConfig())


NO_WAIT = {"frontend.max_mapping_lag": -1}  # the tracker never waits for the mapper: the two share the cores


@pytest.mark.parametrize("flat, preset, threads", [
    ({}, "medium", 2),  # live: the mode's filter, as `sginit run`; tracker and mapper in turn, on both cores
    (NO_WAIT, "medium", 1),
    ({"frontend.mapping_schedule": "pipelined", **NO_WAIT}, "medium", 1),
    ({"replay_bag": "x.mcap", "replay_rate": 1.0, **NO_WAIT}, "medium", 1),  # a real-time replay is live too
    ({"replay_bag": "x.mcap", **NO_WAIT}, "medium", 1),  # full speed: as `sginit run`, so it reproduces it
    ({"frontend.motion_filter_preset": "fast", "frontend.flow_threads": 2, **NO_WAIT}, "fast", 2),  # explicit wins
])
def test_node_resolves_the_motion_filter_and_flow_threads(flat, preset, threads):
    cfg = resolve_auto(_cfg(**flat), node_runtime(_cfg(**flat)))
    assert cfg.frontend.flow_threads == threads and cfg.engine_threads == (0 if flat == {} else 1)
    vo = build_vo(cfg, Priors(new_checkpoint(PriorsMeta(height=64, width=192))))
    assert vo.motion.preset == preset and vo.operator.p.threads == threads


@pytest.mark.slow
@pytest.mark.parametrize("global_ba", [True, False], ids=["global BA", "window only"])
def test_refined_trajectory_in_metres(global_ba):
    """scale.camera_height_m: the trajectory the node writes is in metres. Its engine keeps no retired
    depth: the final global BA's keyframes keep theirs (and their images, for the refined road
    planes), or else the window's, none of them the warm-up's."""
    from sginit_ros.data.synth.trajectory import CAMERA_HEIGHT
    from sginit_ros.data.synthetic import SyntheticSource
    from sginit_ros.eval.trajectory_metrics import trajectory_errors
    from sginit_ros.ros.vo_node import refined_trajectory

    src = SyntheticSource("urban", frames=50, seed=4, size=(192, 640))
    cfg = from_flat({"frontend.final_global_ba": global_ba}, base=SginitConfig())
    said = []
    vo = build_vo(cfg, keep_retired_depth=False)
    for frame in src:
        vo.track(frame)
    metres = trajectory_errors(src.gt_poses, refined_trajectory(vo, CAMERA_HEIGHT, 8, said.append).T_world_cam)
    map_units = trajectory_errors(src.gt_poses, vo.finish().T_world_cam)  # the same run, unscaled
    assert abs(map_units["sim3_scale"] - 1) > 0.5
    assert abs(metres["sim3_scale"] - 1) < 0.05, said
    assert any("refined from their images" in m and "(0 refined" not in m for m in said), said
