"""One checkpoint file holding both networks and what is needed to use them;
importers for Monodepth2 folders and SC-Depth V3 Lightning files.

Everything is read as data (state_file.read_state_file): a checkpoint must never
run code."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from sginit_ros.priors.depth_net import DepthNet
from sginit_ros.priors.pose_net import PoseNet
from sginit_ros.priors.state_file import PriorsError, read_state_file

FORMAT = "sginit_priors"
VERSION = 1


@dataclass
class PriorsMeta:
    height: int = 192
    width: int = 640
    min_depth: float = 0.1
    max_depth: float = 100.0
    upsample: str = "nearest"
    pose_format: str = "axisangle_translation"
    translation_scale: float = 0.01  # PoseNet's translation output scale (0.01 = released networks)
    rotation_scale: float = 0.01  # and its rotation output scale
    mean: float = 0.45
    std: float = 0.225
    source: str = "sginit train"
    epoch: int = 0
    step: int = 0
    train_config: dict = field(default_factory=dict)


def _load_strict(net: torch.nn.Module, state, what: str, path) -> None:
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise PriorsError(f"{path}: the {what} entry is not a dict of tensors")
    state = {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
    expected = net.state_dict()
    for k, v in state.items():
        if k in expected and v.shape != expected[k].shape:
            raise PriorsError(f"{path}: {what} weight {k} has shape {tuple(v.shape)}, the network needs "
                              f"{tuple(expected[k].shape)}")
    missing, unexpected = net.load_state_dict(state, strict=False)
    # torchvision's unused classifier may be absent in encoder-only files
    missing = [k for k in missing if is_prior_weight(k)]
    if missing or unexpected:
        raise PriorsError(f"{path}: {what} weights do not fit: missing {missing[:3]}, unexpected {unexpected[:3]}")


def is_prior_weight(key: str) -> bool:
    """Whether a state-dict entry is one the priors compute with: torchvision's classifier (.fc.) is
    never used, so checkpoints do not store it and it stays at its random initialisation."""
    return ".fc." not in key


@dataclass
class PriorsCheckpoint:
    depth_net: DepthNet
    pose_net: PoseNet
    meta: PriorsMeta
    optimizer: dict | None = None

    def save(self, path: str | Path, half: bool = False, with_optimizer: bool = False) -> None:
        def states(net):
            return {k: (v.half() if half and v.is_floating_point() else v).detach().cpu().clone()
                    for k, v in net.state_dict().items() if is_prior_weight(k)}

        blob = {"format": FORMAT, "version": VERSION, "meta": asdict(self.meta),
                "depth_net": states(self.depth_net), "pose_net": states(self.pose_net)}
        if with_optimizer and self.optimizer is not None:
            blob["optimizer"] = self.optimizer
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(blob, tmp)
        tmp.replace(path)  # a crash mid-write never leaves a half checkpoint


def new_checkpoint(meta: PriorsMeta) -> PriorsCheckpoint:
    return PriorsCheckpoint(DepthNet(meta.upsample), PoseNet(meta.pose_format, meta.translation_scale, meta.rotation_scale), meta)


def load_checkpoint(path: str | Path) -> PriorsCheckpoint:
    blob = read_state_file(path)
    if blob.get("format") != FORMAT:
        raise PriorsError(f"{path}: not an sginit priors checkpoint (import Monodepth2 / SC-Depth files "
                          "with `sginit import-priors`)")
    if blob.get("version", 0) > VERSION:
        raise PriorsError(f"{path}: checkpoint version {blob['version']} is newer than this sginit_ros")
    try:
        meta = PriorsMeta(**blob["meta"])
    except (TypeError, KeyError) as exc:
        raise PriorsError(f"{path}: malformed metadata ({exc})") from None
    ckpt = new_checkpoint(meta)
    _load_strict(ckpt.depth_net, blob.get("depth_net", {}), "DepthNet", path)
    _load_strict(ckpt.pose_net, blob.get("pose_net", {}), "PoseNet", path)
    ckpt.optimizer = blob.get("optimizer")
    return ckpt


# ------------------------------------------------------------------ importers
def _tensors(state: dict) -> dict:
    return {k: v for k, v in state.items() if isinstance(v, torch.Tensor)}


def import_monodepth2(folder: str | Path) -> PriorsCheckpoint:
    """A Monodepth2 model folder: encoder.pth, depth.pth, pose_encoder.pth, pose.pth."""
    folder = Path(folder)
    files = {n: folder / f"{n}.pth" for n in ("encoder", "depth", "pose_encoder", "pose")}
    missing = [str(p) for p in files.values() if not p.is_file()]
    if missing:
        raise PriorsError(f"{folder}: not a Monodepth2 model folder, missing {', '.join(missing)}")
    enc = read_state_file(files["encoder"])
    meta = PriorsMeta(height=int(enc.get("height", 192)), width=int(enc.get("width", 640)),
                      min_depth=0.1, max_depth=100.0, upsample="nearest",
                      pose_format="axisangle_translation", source=f"monodepth2:{folder}")
    ckpt = new_checkpoint(meta)
    depth_state = {f"encoder.{k}": v for k, v in _tensors(enc).items()}
    depth_state.update({f"decoder.{k}": v for k, v in _tensors(read_state_file(files["depth"])).items()})
    _load_strict(ckpt.depth_net, depth_state, "DepthNet", folder)
    pose_state = {f"encoder.{k}": v for k, v in _tensors(read_state_file(files["pose_encoder"])).items()}
    pose_dec = _tensors(read_state_file(files["pose"]))
    for k in ("net.3.weight", "net.3.bias"):  # trained for 2 frames: the first 6 outputs are the pair's
        if k in pose_dec:
            pose_dec[k] = pose_dec[k][:6]
    pose_state.update({f"decoder.{k}": v for k, v in pose_dec.items()})
    _load_strict(ckpt.pose_net, pose_state, "PoseNet", folder)
    return ckpt


def _sc_depth_key(key: str) -> tuple[str, str] | None:
    parts = key.split(".")
    if parts[0] not in ("depth_net", "pose_net"):
        return None
    net, rest = parts[0], parts[1:]
    if rest[0] == "encoder":
        return net, ".".join(rest)
    if net == "depth_net" and rest[0] == "decoder":
        kind, idx = rest[1], int(rest[2])
        slot = {"upconvs0": 2 * idx, "upconvs1": 2 * idx + 1, "dispconvs": 10 + idx}.get(kind)
        return None if slot is None else (net, ".".join(["decoder", "decoder", str(slot)] + rest[3:]))
    if net == "pose_net" and rest[0] == "decoder":
        if rest[1] == "conv_squeeze":
            return net, ".".join(["decoder", "net", "0"] + rest[2:])
        if rest[1] == "convs_pose":
            return net, ".".join(["decoder", "net", str(int(rest[2]) + 1)] + rest[3:])
    return None


def import_sc_depth(path: str | Path, size: tuple[int, int] = (256, 832)) -> PriorsCheckpoint:
    """An SC-Depth (V1-V3) PyTorch-Lightning .ckpt; its depth is 1/(10 sigmoid + 0.01)."""
    blob = read_state_file(path)
    state = blob.get("state_dict", blob)
    nets = {"depth_net": {}, "pose_net": {}}
    for k, v in _tensors(state).items():
        mapped = _sc_depth_key(k)
        if mapped:
            nets[mapped[0]][mapped[1]] = v
    if not nets["depth_net"]:
        raise PriorsError(f"{path}: no depth_net.* weights; not an SC-Depth checkpoint")
    meta = PriorsMeta(height=size[0], width=size[1], min_depth=1.0 / 10.01, max_depth=100.0, upsample="bilinear",
                      pose_format="translation_euler", source=f"sc_depth:{path}")
    ckpt = new_checkpoint(meta)
    _load_strict(ckpt.depth_net, nets["depth_net"], "DepthNet", path)
    if nets["pose_net"]:
        _load_strict(ckpt.pose_net, nets["pose_net"], "PoseNet", path)
    return ckpt
