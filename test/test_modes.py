"""The modes' table and the one resolver of auto values (sginit_ros/modes.py), and torch's
thread count (engine.set_engine_threads), as `sginit run` and vo_node use them."""
import dataclasses

import pytest
import torch

from sginit_ros.config import SginitConfig, flatten, from_flat
from sginit_ros.engine import set_engine_threads
from sginit_ros.modes import BATCH, INIT_MODES, MODE_NAMES, NODE_LIVE, NODE_REPLAY, resolve_auto


@pytest.fixture
def keep_threads():
    n = torch.get_num_threads()
    yield n
    torch.set_num_threads(n)


def test_engine_threads_auto_and_explicit(keep_threads):
    set_engine_threads(resolve_auto(from_flat({}), BATCH))  # batch runs: torch's default is left alone
    assert torch.get_num_threads() == keep_threads
    # vo_node's automatic choice: both cores while its tracker waits for the mapper (the default),
    # else one, the other left to the tracking thread
    set_engine_threads(resolve_auto(from_flat({}), NODE_LIVE))
    assert torch.get_num_threads() == keep_threads
    set_engine_threads(resolve_auto(from_flat({"frontend.max_mapping_lag": -1}), NODE_LIVE))
    assert torch.get_num_threads() == 1
    set_engine_threads(resolve_auto(from_flat({"engine_threads": 2}), NODE_LIVE))  # the user's value wins
    assert torch.get_num_threads() == 2


@pytest.mark.parametrize("lag", [0, -1])
@pytest.mark.parametrize("runtime", [BATCH, NODE_LIVE, NODE_REPLAY])
@pytest.mark.parametrize("mode", MODE_NAMES)
def test_every_auto_value_is_resolved_once_and_explicit_values_stay(mode, runtime, lag):
    cfg = from_flat({"init.mode": mode, "frontend.max_mapping_lag": lag})
    resolved = resolve_auto(cfg, runtime)
    values = flatten(resolved)
    assert not [k for k, v in values.items() if v == "auto" or (k.endswith("scale_anchor_gain") and v < 0)]
    both_cores = runtime == BATCH or lag == 0  # (vo_node: its tracker and mapper never run at once)
    assert resolved.frontend.flow_threads == (2 if both_cores else 1)
    assert resolved.engine_threads == (0 if both_cores else 1)
    assert resolved.init.priors_precision in ("fp32", "bf16")
    # in line everywhere (live: background mapping), with the mode's motion filter
    assert resolved.frontend.mapping_schedule == "inline"
    assert resolved.frontend.motion_filter_preset == INIT_MODES[mode].motion_filter_preset
    assert resolved.frontend.scale_anchor_gain == INIT_MODES[mode].scale_anchor_gain
    assert resolve_auto(resolved, BATCH) == resolved  # (idempotent: a resolved config stays as it is)
    assert flatten(cfg) == flatten(from_flat({"init.mode": mode, "frontend.max_mapping_lag": lag}))  # unchanged
    explicit = dataclasses.replace(cfg, frontend=dataclasses.replace(cfg.frontend, motion_filter_preset="fast",
                                                                     scale_anchor_gain=0.3, flow_threads=3))
    fe = resolve_auto(explicit, runtime).frontend
    assert (fe.motion_filter_preset, fe.scale_anchor_gain, fe.flow_threads) == ("fast", 0.3, 3)


def test_the_table_names_what_each_mode_needs():
    assert MODE_NAMES[0] == SginitConfig().init.mode == "default"
    assert [m for m in MODE_NAMES if not INIT_MODES[m].needs_priors] == ["default", "default_cv"]
    assert [m for m in MODE_NAMES if not INIT_MODES[m].bundle_adjustment] == ["posenet_only"]
    assert [m for m in MODE_NAMES if INIT_MODES[m].scale_anchor_gain > 0] == ["sginit"]


@pytest.mark.parametrize("native", ["0", "1"])
def test_the_priors_runtime_follows_the_cpu(native, monkeypatch):
    """auto: fp32 on ONNX Runtime without native bf16, bf16 on OpenVINO with it (bench/priors_speed.py);
    CUDA keeps torch; an explicit runtime or precision stands."""
    from sginit_ros.cpu_info import NATIVE_BF16_ENV

    monkeypatch.setenv(NATIVE_BF16_ENV, native)
    init = resolve_auto(from_flat({}), BATCH).init
    assert (init.priors_precision, init.priors_runtime) == (("bf16", "openvino") if native == "1"
                                                            else ("fp32", "onnxruntime"))
    cuda = resolve_auto(from_flat({"device": "cuda"}), BATCH).init
    assert (cuda.priors_precision, cuda.priors_runtime) == ("fp32", "torch")
    assert resolve_auto(from_flat({"init.priors_precision": "fp32"}), BATCH).init.priors_runtime == "onnxruntime"
    assert resolve_auto(from_flat({"init.priors_runtime": "torch"}), BATCH).init.priors_runtime == "torch"


def test_the_engine_summary_names_resolved_values():
    """What bench JSONs report: after resolve_auto, no setting is left as "auto"."""
    from sginit_ros.modes import engine_summary

    summary = engine_summary(resolve_auto(from_flat({"init.mode": "sginit", "frontend.max_mapping_lag": -1}), NODE_LIVE))
    assert summary["init_mode"] == "sginit" and summary["engine_threads"] == 1 and summary["flow_threads"] == 1
    assert summary["priors_runtime"] in ("onnxruntime", "openvino") and "auto" not in summary.values()


def test_a_bench_over_several_modes_names_each_ones_engine():
    """`sginit bench` JSON: each mode resolves its own auto settings."""
    from sginit_ros.modes import engine_summaries

    engines = engine_summaries(from_flat({"init.mode": "default"}), ("default", "sginit"))
    assert [e["init_mode"] for e in engines.values()] == ["default", "sginit"]
    assert (engines["default"]["motion_filter_preset"], engines["sginit"]["motion_filter_preset"]) == (
        "ultrafast", "medium")
    assert all("auto" not in e.values() and e["flow_threads"] == 2 for e in engines.values())
