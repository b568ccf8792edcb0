"""`sginit bench`: every requested mode runs on each drive; failures and medians are counted right."""
import pytest
import torch

from sginit_ros import ablation
from sginit_ros.config import SginitConfig, from_flat
from sginit_ros.data.frame import DataError
from sginit_ros.priors.checkpoint import PriorsMeta, new_checkpoint


def test_suite_runs_each_mode_once_per_checkpoint_and_summarises(tmp_path):
    torch.manual_seed(0)
    ckpt = tmp_path / "p.pt"
    new_checkpoint(PriorsMeta(height=64, width=192, translation_scale=1.0)).save(ckpt)
    cfg = from_flat({"frontend.image_height": 96, "frontend.image_width": 320, "frontend.warmup_keyframes": 3,
                     "frontend.window_keyframes": 4}, base=SginitConfig())
    suite = ablation.Suite(("urban",), (1,), 10, ("default", "posenet_only"), False)
    seen = []
    rows = ablation.run_suite(suite, {"a": str(ckpt), "b": str(ckpt)}, cfg, on_row=lambda rs: seen.append(len(rs)))
    assert seen == [1, 2, 3]  # the rows so far after every run
    assert [(r["mode"], r["priors"]) for r in rows] == [("default", "-"), ("posenet_only", "a"), ("posenet_only", "b")]
    assert rows[1]["ate_sim3"] == rows[2]["ate_sim3"]  # same checkpoint, same drive: same result
    for r in rows:
        assert r["failed"] == (r["ate_sim3_pct"] > ablation.FAILURE_PCT or r["lost_frames"] > 0) and r["fps"] > 0
    table = ablation.markdown_table(ablation.summarise(rows))
    assert table.count("\n") == 2 + 3 and "| urban | posenet_only | b | 1 |" in table
    # no checkpoint given: the priors modes run with the shipped one
    shipped = ablation.run_suite(ablation.Suite(("urban",), (1,), 6, ("posenet_only",), False), {}, cfg)
    assert [(r["mode"], r["priors"]) for r in shipped] == [("posenet_only", "shipped")]


def test_summary_takes_medians_and_counts_failures():
    rows = [{"sequence": f"fast/{s}", "mode": "sginit", "priors": "g", "ate": a, "ate_sim3": a, "ate_sim3_pct": p,
             "ate_sim3_true_step_lengths": a / 4, "failed": p > 5, "fps": 10.0, "lost_frames": 0}
            for s, a, p in ((1, 1.0, 2.0), (2, 3.0, 9.0), (3, 2.0, 4.0))]
    (s,) = ablation.summarise(rows)
    assert s["ate_sim3"] == 2.0 and s["ate_sim3_pct"] == 4.0 and s["failures"] == 1 and s["runs"] == 3
    assert s["ate_sim3_true_step_lengths"] == 0.5
    assert "| fast | sginit | g | 3 | 2.0 | 2.0 | 4.0 | 0.5 | 1 | 10.0 |" in ablation.markdown_table([s])


def test_with_modes_keeps_the_suites_order_and_rejects_unknown_modes():
    paper = ablation.SUITES["paper"]
    assert ablation.with_modes(paper, ["sginit", "default"]).modes == ("default", "sginit")
    assert ablation.with_modes(paper, None) is paper
    with pytest.raises(DataError, match="unknown init mode"):
        ablation.with_modes(paper, ["sginit", "droid"])


def test_bench_cli_takes_modes():
    from sginit_ros.cli import build_parser

    args = build_parser().parse_args(["bench", "--suite", "paper", "--modes", "sginit", "depth_only",
                                      "--seeds", "1000", "1001"])
    assert args.modes == ["sginit", "depth_only"] and args.seeds == [1000, 1001]
    assert ablation.with_seeds(ablation.SUITES["paper"], args.seeds).seeds == (1000, 1001)
    assert ablation.with_seeds(ablation.SUITES["paper"], None) is ablation.SUITES["paper"]
    with pytest.raises(SystemExit):
        build_parser().parse_args(["bench", "--modes", "droid"])


def test_suite_runs_the_final_global_ba_when_the_config_asks_for_it():
    # `sginit bench --config` must measure what `sginit run --config` would run
    base = {"frontend.image_height": 96, "frontend.image_width": 320, "frontend.warmup_keyframes": 3,
            "frontend.window_keyframes": 4}
    suite = ablation.Suite(("urban",), (1,), 24, ("default",), False)
    plain = ablation.run_suite(suite, {}, from_flat(base, base=SginitConfig()))
    refined = ablation.run_suite(suite, {}, from_flat({**base, "frontend.final_global_ba": True}, base=SginitConfig()))
    assert plain[0]["ate_sim3"] != refined[0]["ate_sim3"]
