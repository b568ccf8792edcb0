import csv
import os
import re
import socket
import subprocess
import sys

import numpy as np
import pytest

from sginit_ros.priors.checkpoint import load_checkpoint
from sginit_ros.training.trainer import TrainConfig, resume_path, train
from sginit_ros.training.zero_shot import PseudoDepthFolder, write_simulated
from sginit_ros.data.kitti import KittiOdometry


def _fixed_batch_photo(ckpt, sequence_root, seed=5):
    """Photometric loss of the given networks on a fixed batch (no augmentation)."""
    import torch

    from sginit_ros.training.dataset import TripletDataset, load_sequence
    from sginit_ros.training.trainer import PriorsModel

    data = TripletDataset([load_sequence(str(sequence_root), (64, 192))])
    batch = torch.utils.data.default_collate([data[i] for i in range(0, len(data), 2)])
    model = PriorsModel(ckpt, TrainConfig()).train()  # batch statistics, as in training
    torch.manual_seed(seed)
    with torch.no_grad():
        return float(model(batch["images"], batch["K"], batch["images"])["photo"])


def test_loss_falls_over_12_steps_and_resume_continues(tiny_synth, tmp_path):
    import torch

    from sginit_ros.priors.checkpoint import PriorsMeta, new_checkpoint

    out = tmp_path / "p.pt"
    # the drive six times over: the 12 steps end inside the first epoch (30 steps), whose checkpoint
    # is written when they run out. 12 steps give after/before 0.74 on seeds 3 and 4, as 30 did
    # (0.69-0.73). Monodepth2's small pose output scale: with the default 1.0 the photometric loss
    # stays flat for the first few hundred steps (measured on the demo recipe).
    cfg = TrainConfig(inputs=[str(tiny_synth)] * 6, out=str(out), size=(64, 192), epochs=100, max_steps=12, batch=2,
                      lr=5e-4, jitter=False, flip=False, seed=3, translation_scale=0.01)
    torch.manual_seed(cfg.seed)  # the trainer's own start: same seed, same initial weights
    before = _fixed_batch_photo(new_checkpoint(PriorsMeta(height=64, width=192, translation_scale=cfg.translation_scale)),
                                tiny_synth)
    summary = train(cfg, log=lambda m: None)
    rows = list(csv.DictReader(open(tmp_path / "p.csv")))
    assert len(rows) == 12 and summary["steps"] == 12
    after = _fixed_batch_photo(load_checkpoint(out), tiny_synth)
    assert after < 0.9 * before, (before, after)
    ckpt = load_checkpoint(out)
    assert ckpt.meta.step == 12 and ckpt.meta.train_config["lr"] == 5e-4
    # the same output again needs --force; resuming continues the step count
    with pytest.raises(Exception, match="exists"):
        train(cfg, log=lambda m: None)
    cfg2 = TrainConfig(**{**cfg.__dict__, "resume": str(resume_path(out)), "max_steps": 14})
    assert train(cfg2, log=lambda m: None)["steps"] == 14
    assert len(list(csv.DictReader(open(tmp_path / "p.csv")))) == 14


def test_zero_shot_guided_step_and_simulated_provider(tiny_synth, tmp_path):
    source = KittiOdometry(tiny_synth)
    zs = tmp_path / "zs"
    write_simulated(source, zs, seed=1)
    folder = PseudoDepthFolder(zs, len(source))
    assert folder.kind == "disparity"
    gt, sim = source.depth(3), folder[3]
    valid = gt > 0
    assert not np.allclose(sim[valid], gt[valid])  # degraded, not the ground truth
    ranks = lambda a: np.argsort(np.argsort(a))  # noqa: E731
    corr = np.corrcoef(ranks(sim[valid]), ranks(gt[valid]))[0, 1]
    assert corr > 0.8  # but ordered like it
    cfg = TrainConfig(inputs=[str(tiny_synth)], zero_shot=[str(zs)], out=str(tmp_path / "g.pt"), size=(64, 192),
                      max_steps=2, batch=2)
    train(cfg, log=lambda m: None)
    row = list(csv.DictReader(open(tmp_path / "g.csv")))[-1]
    assert float(row["normal"]) > 0 and float(row["rank"]) > 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(240)
def test_ddp_two_cpu_processes_agree_on_weights(tiny_synth, tmp_path):
    out = tmp_path / "ddp.pt"
    env = dict(os.environ, OMP_NUM_THREADS="1", MASTER_ADDR="127.0.0.1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(_free_port()), "-m", "sginit_ros.cli", "train", "--input", str(tiny_synth),
           "--out", str(out), "--size", "64x192", "--batch", "2", "--max-steps", "3", "--threads", "1"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    sums = dict(re.findall(r"rank (\d) weights checksum (\S+)", proc.stderr))
    assert set(sums) == {"0", "1"}, proc.stderr[-2000:]
    assert sums["0"] == sums["1"]
    assert load_checkpoint(out).meta.step == 3
    # no terminal, so no progress bar: rank 0 logs the last step instead (and every PROGRESS_EVERY)
    assert re.search(r"step 3/3 loss \S+ photo \S+ \S+ s/step", proc.stdout + proc.stderr), proc.stdout[-2000:]


def test_flip_mirrors_images_intrinsics_and_pseudo_depth_together():
    import torch

    from sginit_ros.training.trainer import augment

    images = torch.rand(8, 3, 3, 4, 6)
    pseudo = images[:, 1, :1].clone()  # pseudo-depth laid out like the target image
    K = torch.tensor([[5.0, 0, 2.0], [0, 5.0, 1.5], [0, 0, 1]]).expand(8, 3, 3).clone()
    cfg = TrainConfig(jitter=False, flip=True)
    out, K2, _, p2, _ = augment(images, K, cfg, torch.Generator().manual_seed(1), pseudo)
    flipped = K2[:, 0, 2] != K[:, 0, 2]
    assert flipped.any() and (~flipped).any()
    assert torch.equal(p2, out[:, 1, :1])  # still aligned with its image
    assert torch.allclose(K2[flipped, 0, 2], 6 - 1 - K[flipped, 0, 2])


def test_pose_only_training_keeps_the_depthnet_and_can_start_a_fresh_posenet(tiny_synth, tmp_path):
    import torch

    from sginit_ros.priors.checkpoint import PriorsMeta, new_checkpoint

    start = tmp_path / "start.pt"
    torch.manual_seed(11)
    new_checkpoint(PriorsMeta(height=64, width=192)).save(start)
    cfg = TrainConfig(inputs=[str(tiny_synth)], out=str(tmp_path / "pose.pt"), size=(64, 192), max_steps=2, batch=2,
                      init_from=str(start), freeze_depth=True, new_pose=True, checkpoint_every_epoch=False,
                      rotation_weight=1.0)
    train(cfg, log=lambda m: None)
    row = list(csv.DictReader(open(tmp_path / "pose.csv")))[-1]
    assert float(row["rotation"]) > 0  # the two-view rotation loss took part
    before, after = load_checkpoint(start), load_checkpoint(cfg.out)
    kept = after.depth_net.state_dict()
    for name, a in before.depth_net.state_dict().items():
        if ".fc." not in name:  # (the classifier head is never used nor stored)
            assert torch.equal(a, kept[name]), name  # weights and batch-norm statistics alike
    moved = [not torch.equal(a, b) for a, b in zip(before.pose_net.parameters(), after.pose_net.parameters())]
    assert all(moved)  # fresh weights (new_pose), then trained
    assert after.meta.translation_scale == cfg.translation_scale


def test_train_reads_a_frame_folder_with_the_intrinsics_given(tiny_synth, tmp_path, capsys):
    """A folder of frames without K.txt (a dashcam export) trains with --intrinsics."""
    import shutil

    from sginit_ros.cli import main
    from sginit_ros.data.kitti import KittiOdometry

    source = KittiOdometry(tiny_synth)
    folder = tmp_path / "frames"
    folder.mkdir()
    for path in source.image_files:
        shutil.copy(path, folder / path.name)
    args = ["train", "--input", str(folder), "--size", "64x192", "--batch", "2", "--max-steps", "1", "--threads", "1"]
    assert main([*args, "--out", str(tmp_path / "no_k.pt")]) == 2
    assert "no K.txt" in capsys.readouterr().err
    K = source.K
    assert main([*args, "--out", str(tmp_path / "p.pt"), "--intrinsics",
                 f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"]) == 0
    ckpt = load_checkpoint(tmp_path / "p.pt")
    assert ckpt.meta.step == 1 and ckpt.meta.train_config["intrinsics"] == [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]


def test_guided_and_unguided_recordings_train_together(tiny_synth, tmp_path):
    """A real recording has no pseudo-depth: its samples get no guidance loss (and no 0/0 gradients)
    while the guided recording's do, batch by batch."""
    from sginit_ros.data.kitti import KittiOdometry

    zs = tmp_path / "zs"
    write_simulated(KittiOdometry(tiny_synth), zs, seed=1)
    cfg = TrainConfig(inputs=[str(tiny_synth), str(tiny_synth)], zero_shot=[str(zs), "none"], out=str(tmp_path / "m.pt"),
                      size=(64, 192), epochs=1, max_steps=6, batch=2, jitter=False, si_weight=0.5, seed=0)
    summary = train(cfg, log=lambda m: None)
    rows = list(csv.DictReader(open(tmp_path / "m.csv")))
    assert summary["steps"] == 6 and all(np.isfinite(float(r["loss"])) for r in rows)
    assert {"normal", "rank", "si_log"} <= set(rows[0])
    # some batches hold guided samples and some none: the guidance term is there only where it can be
    assert any(float(r["rank"]) > 0 for r in rows) and any(float(r["rank"]) == 0 for r in rows)
