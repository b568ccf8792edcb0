"""`sginit run --adapt-priors`: fine-tunes the priors on the recording, then runs the VO with them."""
import json

import torch

from sginit_ros.cli import main
from sginit_ros.priors.checkpoint import PriorsMeta, load_checkpoint, new_checkpoint


def test_run_adapts_the_priors_on_the_recording_first(tiny_synth, tmp_path, capsys):
    torch.manual_seed(0)
    original = tmp_path / "priors.pt"
    new_checkpoint(PriorsMeta(height=64, width=192, translation_scale=1.0)).save(original)
    out = tmp_path / "run"
    rc = main(["run", "--input", str(tiny_synth), "--out", str(out), "--init", "sginit", "--priors", str(original),
               "--size", "64x192", "--adapt-priors", "3"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["adaptation"]["steps"] == 3 and summary["metrics"]["ate_sim3"] >= 0
    adapted = load_checkpoint(out / "adapted_priors.pt")
    before = load_checkpoint(original)
    changed = [not torch.equal(a, b) for a, b in zip(adapted.depth_net.state_dict().values(),
                                                       before.depth_net.state_dict().values())]
    assert any(changed) and adapted.meta.step == 3 and adapted.meta.translation_scale == 1.0
    assert not (out / "adapted_priors.resume.pt").exists()  # a short fine-tune keeps only its result
    assert str(out / "adapted_priors.pt") in (out / "config.yaml").read_text()  # the run used the adapted priors
    assert "adapt_seconds" in json.loads((out / "timing.json").read_text())


def test_adapt_priors_needs_a_priors_mode(tiny_synth, tmp_path, capsys):
    assert main(["run", "--input", str(tiny_synth), "--out", str(tmp_path / "r"), "--adapt-priors", "5"]) == 2
    assert "needs a priors mode" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
