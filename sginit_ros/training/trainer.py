"""`sginit train`: self-supervised DepthNet + PoseNet training on plain video
(Monodepth2-style losses, optional SC-Depth V3-style zero-shot guidance), on
one device or under torchrun with DDP (gloo on CPU, nccl on GPU)."""
from __future__ import annotations

import csv
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from sginit_ros.data.frame import DataError
from sginit_ros.geometry.camera import intrinsics_matrix
from sginit_ros.priors.api import resolve_device
from sginit_ros.priors.checkpoint import PriorsCheckpoint, PriorsMeta, load_checkpoint, new_checkpoint
from sginit_ros.training.dataset import TripletDataset, load_sequence
from sginit_ros.training.epipolar import mirror_rotations
from sginit_ros.priors.depth_net import SCALES, sigmoid_to_inv_depth
from sginit_ros.training.losses import (edge_aware_smoothness, min_reprojection_loss, normal_loss, ranking_loss,
                                     rotation_loss, scale_invariant_log_loss)
from sginit_ros.training.reprojection import warp_source
from sginit_ros.priors.state_file import PriorsError

PROGRESS_EVERY = 50  # steps between progress lines when there is no terminal for the bar


@dataclass
class TrainConfig:
    inputs: list[str] = field(default_factory=list)
    intrinsics: list[float] | None = None  # fx, fy, cx, cy for inputs without their own (videos, K-less folders)
    crop_center_y: float = -1.0  # as frontend.crop_center_y: crop other aspect ratios to the training size's
    out: str = "priors.pt"
    size: tuple[int, int] = (192, 640)
    epochs: int = 20
    max_steps: int = 0  # 0 = no limit
    batch: int = 4
    lr: float = 1e-4
    lr_step_epochs: int = 15  # Monodepth2's StepLR(15, 0.1)
    zero_shot: list[str] = field(default_factory=list)  # one folder per input, or empty
    zero_shot_kind: str = "auto"
    device: str = "cpu"
    resume: str | None = None
    init_from: str | None = None  # start from these weights with a fresh optimizer (fine-tuning)
    freeze_depth: bool = False  # train the PoseNet only, against a fixed (trained) DepthNet
    new_pose: bool = False  # with init_from: start the PoseNet from fresh weights
    checkpoint_every_epoch: bool = True  # False: only the final weights, no .resume.pt (short fine-tuning)
    imagenet: str | None = None
    min_depth: float = 0.1
    max_depth: float = 100.0
    translation_scale: float = 1.0  # PoseNet translation gain; 0.01 (Monodepth2's) learns far too slowly here
    rotation_scale: float = 0.01  # PoseNet rotation gain (Monodepth2's 0.01)
    smoothness: float = 1e-4  # paper IV-C
    normal_weight: float = 0.1
    rank_weight: float = 0.1
    si_weight: float = 0.0  # scale-invariant log loss against the pseudo-depth (beyond SC-Depth V3)
    rotation_weight: float = 0.0  # PoseNet rotation vs two-view (essential-matrix) rotation of the frames
    jitter: bool = True
    flip: bool = True
    seed: int = 0
    half: bool = False  # store the final weights in fp16
    threads: int = 0  # torch CPU threads per process, 0 = torch's choice
    force: bool = False


def resume_path(out: str | Path) -> Path:
    out = Path(out)
    return out.with_name(out.stem + ".resume" + out.suffix)


class PriorsModel(nn.Module):
    """Both networks and the training loss in one module, so DDP syncs them together."""

    def __init__(self, ckpt: PriorsCheckpoint, cfg: TrainConfig):
        super().__init__()
        self.depth_net, self.pose_net = ckpt.depth_net, ckpt.pose_net
        self.cfg = cfg

    def train(self, mode: bool = True) -> "PriorsModel":
        super().train(mode)
        if self.cfg.freeze_depth:
            self.depth_net.eval()  # a fixed DepthNet keeps its batch-norm statistics too
        return self

    def forward(self, images: torch.Tensor, K: torch.Tensor, net_images: torch.Tensor,
                pseudo: torch.Tensor | None = None, rotations: tuple | None = None) -> dict:
        """rotations: (B×2×3 two-view rotation vectors of pairs (t-1, t), (t, t+1), B×2 valid)."""
        cfg = self.cfg
        prev, tgt, nxt = images[:, 0], images[:, 1], images[:, 2]
        n_prev, n_tgt, n_nxt = net_images[:, 0], net_images[:, 1], net_images[:, 2]
        if cfg.freeze_depth:
            with torch.no_grad():
                sigmoids = self.depth_net(n_tgt)
        else:
            sigmoids = self.depth_net(n_tgt)
        T_nxt_tgt = self.pose_net(n_tgt, n_nxt)  # net(a, b) = T_b_a
        T_tgt_prev = self.pose_net(n_prev, n_tgt)
        T_prev_tgt = torch.linalg.inv(T_tgt_prev)
        h, w = tgt.shape[-2:]
        photo = smooth = masked = 0.0
        depth0 = None
        for s, sig in zip(SCALES, sigmoids):
            inv = sigmoid_to_inv_depth(F.interpolate(sig, size=(h, w), mode="bilinear", align_corners=False),
                                       cfg.min_depth, cfg.max_depth)
            depth = 1.0 / inv
            if s == 0:
                depth0 = depth
            warped = [warp_source(src, depth, T, K)[0] for src, T in ((prev, T_prev_tgt), (nxt, T_nxt_tgt))]
            p, m = min_reprojection_loss(tgt, warped, [prev, nxt])
            photo = photo + p / len(SCALES)
            masked = masked + m / len(SCALES)
            small = F.interpolate(tgt, size=sig.shape[-2:], mode="area") if s else tgt
            smooth = smooth + cfg.smoothness / (2 ** s) * edge_aware_smoothness(sig, small) / len(SCALES)
        out = {"photo": photo, "smooth": smooth, "automasked": masked}
        total = photo + smooth
        # the guidance only shapes the depth, and only of the samples that have some (a batch may mix
        # guided recordings with real video; a sample without any would give 0/0 gradients)
        guided = (pseudo > 0).flatten(1).any(1) if pseudo is not None and not cfg.freeze_depth else None
        if guided is not None and bool(guided.any()):
            if not bool(guided.all()):
                depth0, pseudo, K = depth0[guided], pseudo[guided], K[guided]
            valid = pseudo > 0
            out["normal"] = normal_loss(depth0, pseudo.clamp(min=1e-3), valid, K)
            out["rank"] = ranking_loss(depth0, pseudo, valid)
            total = total + cfg.normal_weight * out["normal"] + cfg.rank_weight * out["rank"]
            if cfg.si_weight > 0:
                out["si_log"] = scale_invariant_log_loss(depth0, pseudo, valid)
                total = total + cfg.si_weight * out["si_log"]
        elif guided is not None:  # (the same columns in the log either way)
            out["normal"] = out["rank"] = photo * 0
            if cfg.si_weight > 0:
                out["si_log"] = photo * 0
        if rotations is not None and cfg.rotation_weight > 0:
            out["rotation"] = rotation_loss(torch.stack([T_tgt_prev[:, :3, :3], T_nxt_tgt[:, :3, :3]], 1),
                                            *rotations)
            total = total + cfg.rotation_weight * out["rotation"]
        out["loss"] = total
        return out


def augment(images: torch.Tensor, K: torch.Tensor, cfg: TrainConfig, gen: torch.Generator,
            pseudo: torch.Tensor | None = None, rotations: torch.Tensor | None = None):
    """Flip (images, principal point and pseudo-depth alike) for the loss and the
    networks; colour jitter and occasional grey only for what the networks see."""
    b = images.shape[0]
    if cfg.flip:
        flip = torch.rand(b, generator=gen) < 0.5
        if flip.any():
            images = images.clone()
            K = K.clone()
            images[flip] = images[flip].flip(-1)
            K[flip, 0, 2] = images.shape[-1] - 1 - K[flip, 0, 2]
            if pseudo is not None:  # guidance must be mirrored with its image
                pseudo = pseudo.clone()
                pseudo[flip] = pseudo[flip].flip(-1)
            if rotations is not None:  # and a mirrored pair turns the other way
                rotations = rotations.clone()
                rotations[flip] = mirror_rotations(rotations[flip])
    net = images
    if cfg.jitter:
        r = lambda lo, hi: lo + (hi - lo) * torch.rand(b, 1, 1, 1, 1, generator=gen)  # noqa: E731
        net = images * r(0.8, 1.2)  # brightness
        mean = net.mean((2, 3, 4), keepdim=True)
        net = (net - mean) * r(0.8, 1.2) + mean  # contrast
        grey = net.mean(2, keepdim=True)
        net = (net - grey) * r(0.8, 1.2) + grey  # saturation
        make_grey = (torch.rand(b, generator=gen) < 0.2).view(b, 1, 1, 1, 1)
        net = torch.where(make_grey, net.mean(2, keepdim=True).expand_as(net), net).clamp(0, 1)
    return images, K, net, pseudo, rotations


def _distributed() -> tuple[int, int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))


def weights_checksum(model: nn.Module) -> float:
    with torch.no_grad():
        return float(sum(p.double().sum() for p in model.parameters()))


def _initial_checkpoint(cfg: TrainConfig) -> tuple[PriorsCheckpoint, int, int, dict | None]:
    meta = PriorsMeta(height=cfg.size[0], width=cfg.size[1], min_depth=cfg.min_depth, max_depth=cfg.max_depth,
                      translation_scale=cfg.translation_scale, rotation_scale=cfg.rotation_scale)
    if cfg.resume or cfg.init_from:
        path = cfg.resume or cfg.init_from
        ckpt = load_checkpoint(path)
        if (ckpt.meta.height, ckpt.meta.width) != tuple(cfg.size):
            raise PriorsError(f"{path} was trained at {ckpt.meta.height}x{ckpt.meta.width}, "
                              f"not {cfg.size[0]}x{cfg.size[1]}; pass --size to match")
        if cfg.resume:
            return ckpt, ckpt.meta.epoch, ckpt.meta.step, ckpt.optimizer
        ckpt.meta.source = f"fine-tuned from {path}"  # init_from: new schedule, fresh optimizer
        if cfg.new_pose:
            ckpt.pose_net = new_checkpoint(meta).pose_net
            ckpt.meta.translation_scale, ckpt.meta.rotation_scale = cfg.translation_scale, cfg.rotation_scale
        return ckpt, 0, 0, None
    ckpt = new_checkpoint(meta)
    if cfg.imagenet:
        ckpt.depth_net.encoder.load_imagenet(cfg.imagenet)
        ckpt.pose_net.encoder.load_imagenet(cfg.imagenet)
    return ckpt, 0, 0, None


def _check_output(cfg: TrainConfig) -> None:
    out = Path(cfg.out)
    resuming_here = cfg.resume and Path(cfg.resume).resolve() in (out.resolve(), resume_path(out).resolve())
    log_file = out.with_suffix(".csv")
    for path in (out, log_file):
        if path.exists() and not (cfg.force or resuming_here):
            raise DataError(f"{path} exists; pass --force to overwrite it or --resume it")
    if log_file.exists() and not resuming_here:
        log_file.unlink()
    out.parent.mkdir(parents=True, exist_ok=True)


def train(cfg: TrainConfig, log=print, sources: list | None = None) -> dict:
    """sources: opened frame sources to train on instead of loading cfg.inputs."""
    rank, world, local_rank = _distributed()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if rank == 0:
        _check_output(cfg)
    if cfg.zero_shot and len(cfg.zero_shot) != len(cfg.inputs):
        raise DataError(f"--zero-shot needs one folder per input ({len(cfg.inputs)}), got {len(cfg.zero_shot)}")
    device = resolve_device(f"cuda:{local_rank}" if cfg.device.startswith("cuda") else cfg.device)
    if world > 1:
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    torch.manual_seed(cfg.seed)
    K = intrinsics_matrix(*cfg.intrinsics) if cfg.intrinsics else None
    sequences = [load_sequence(spec, cfg.size, cfg.zero_shot[i] if cfg.zero_shot else None, cfg.zero_shot_kind,
                               rotations=cfg.rotation_weight > 0, intrinsics=K, crop_center_y=cfg.crop_center_y)
                 for i, spec in enumerate(sources if sources is not None else cfg.inputs)]
    dataset = TripletDataset(sequences)
    ckpt, epoch0, step, opt_state = _initial_checkpoint(cfg)
    ckpt.meta.train_config = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
    model = PriorsModel(ckpt, cfg).to(device)
    if cfg.freeze_depth:
        model.depth_net.requires_grad_(False)  # (DDP then leaves it out of the gradient sync)
    ddp_model = model
    if world > 1:
        ddp_model = nn.parallel.DistributedDataParallel(model, device_ids=[local_rank] if device.type == "cuda" else None)
    trained = model.pose_net if cfg.freeze_depth else model
    optim = torch.optim.Adam(trained.parameters(), lr=cfg.lr)
    if opt_state:
        optim.load_state_dict(opt_state)
    sampler = torch.utils.data.DistributedSampler(dataset, world, rank, shuffle=True, seed=cfg.seed) if world > 1 else None
    loader = torch.utils.data.DataLoader(dataset, batch_size=cfg.batch, shuffle=sampler is None, sampler=sampler,
                                         drop_last=len(dataset) >= cfg.batch * world, num_workers=0,
                                         generator=torch.Generator().manual_seed(cfg.seed + epoch0))
    steps_per_epoch = len(loader)
    total_steps = cfg.epochs * steps_per_epoch
    if cfg.max_steps:
        total_steps = min(total_steps, cfg.max_steps)
    if rank == 0:
        log(f"training on {len(dataset)} triplets from {len(sequences)} input(s) at {cfg.size[0]}x{cfg.size[1]}, "
            f"{world} process(es), {steps_per_epoch} steps/epoch, {total_steps} steps in all")
    gen = torch.Generator().manual_seed(cfg.seed * 1000 + rank)
    csv_path = Path(cfg.out).with_suffix(".csv")
    bar = None
    if rank == 0:
        from tqdm import tqdm

        bar = tqdm(total=total_steps, initial=min(step, total_steps), desc="train", unit="step", file=sys.stderr,
                   dynamic_ncols=True, disable=None)
    history = []
    first_step = step  # (resumed runs start past 0)
    t0 = time.time()
    epoch = epoch0
    try:
        while step < total_steps:
            if sampler is not None:
                sampler.set_epoch(epoch)
            for g in optim.param_groups:
                g["lr"] = cfg.lr * (0.1 ** (epoch // cfg.lr_step_epochs))
            model.train()
            for batch in loader:
                if step >= total_steps:
                    break
                images, K, net, pseudo, rot = augment(batch["images"], batch["K"], cfg, gen, batch.get("pseudo"),
                                                      batch.get("rotations"))
                rotations = None if rot is None else (rot.to(device), batch["rotations_valid"].to(device))
                losses = ddp_model(images.to(device), K.to(device), net.to(device),
                                   None if pseudo is None else pseudo.to(device), rotations)
                if not torch.isfinite(losses["loss"]):
                    raise PriorsError(f"loss became {float(losses['loss'])} at step {step}; lower --lr")
                optim.zero_grad(set_to_none=True)
                losses["loss"].backward()
                optim.step()
                step += 1
                row = {"step": step, "epoch": epoch, "lr": optim.param_groups[0]["lr"],
                       "seconds": round(time.time() - t0, 2)}
                row.update({k: round(float(v.detach()) if torch.is_tensor(v) else float(v), 6) for k, v in losses.items()})
                history.append(row)
                if rank == 0:
                    _append_csv(csv_path, row)
                    bar.update(1)
                    bar.set_postfix(loss=f"{row['loss']:.4f}", photo=f"{row['photo']:.4f}")
                    if bar.disable and (step % PROGRESS_EVERY == 0 or step == total_steps):
                        # (no terminal, no bar: a log or nohup run still shows how far it got)
                        log(f"step {step}/{total_steps} loss {row['loss']:.4f} photo {row['photo']:.4f} "
                            f"{row['seconds'] / (step - first_step):.2f} s/step")
            epoch += 1
            if rank == 0 and (cfg.checkpoint_every_epoch or step >= total_steps):
                _save(ckpt, model, optim, cfg, epoch, step)
    finally:
        if bar is not None:
            bar.close()
    checksum = weights_checksum(model)
    print(f"rank {rank} weights checksum {checksum:.9e}", file=sys.stderr, flush=True)
    if world > 1:
        torch.distributed.barrier()
        torch.distributed.destroy_process_group()
    first = history[0]["loss"] if history else math.nan
    last = history[-1]["loss"] if history else math.nan
    return {"out": str(cfg.out), "steps": step, "epochs": epoch, "first_loss": first, "last_loss": last,
            "seconds": round(time.time() - t0, 1), "log": str(csv_path), "weights_checksum": checksum}


def _append_csv(path: Path, row: dict) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)


def _save(ckpt: PriorsCheckpoint, model: PriorsModel, optim, cfg: TrainConfig, epoch: int, step: int) -> None:
    ckpt.depth_net, ckpt.pose_net = model.depth_net, model.pose_net
    ckpt.meta.epoch, ckpt.meta.step = epoch, step
    ckpt.optimizer = optim.state_dict()
    if cfg.checkpoint_every_epoch:
        ckpt.save(resume_path(cfg.out), half=False, with_optimizer=True)
    ckpt.save(cfg.out, half=cfg.half)

