"""Figures of a run: the top view of trajectories against ground truth."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _sim3_aligned_xyz(est: np.ndarray, gt: np.ndarray) -> np.ndarray | None:
    from evo.core.trajectory import PosePath3D

    e = PosePath3D(poses_se3=list(est))
    try:
        e.align(PosePath3D(poses_se3=list(gt)), correct_scale=True)
    except Exception:  # noqa: BLE001 - degenerate alignment: the caller plots unaligned
        return None
    return e.positions_xyz


def plot_trajectories(path: Path, estimates: dict[str, np.ndarray], gt: np.ndarray | None, title: str) -> None:
    """Top view (x, z) of one or more estimates, each Sim(3)-aligned to the ground truth when given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    if gt is not None:
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], "k-", lw=2, label="ground truth")
    colours = ("tab:orange", "tab:blue", "tab:green", "tab:red", "tab:purple")
    for n, (name, est) in enumerate(estimates.items()):
        xyz = _sim3_aligned_xyz(est, gt) if gt is not None else None
        if xyz is None:
            xyz, how = est[:, :3, 3], "" if gt is None else " (not aligned)"
        else:
            how = " (Sim(3)-aligned)"
        ax.plot(xyz[:, 0], xyz[:, 2], "-", color=colours[n % len(colours)], lw=1.5, label=name + how)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_prior_depth(path: Path, priors, source, frames: list[int], size: tuple[int, int],
                     crop_center_y: float = -1.0) -> list[int]:
    """One row per frame: the image as the priors see it (working size, crop applied) beside
    DepthNet's inverse depth, for a person to look at. Returns the frames drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sginit_ros.data.frame import fit_frame

    frames = [i for i in frames if 0 <= i < len(source)]
    fig, axes = plt.subplots(len(frames), 2, figsize=(12, 2.0 * len(frames)), squeeze=False)
    for row, i in zip(axes, frames):
        image = fit_frame(source[i], size, crop_center_y).image
        inv = priors.inv_depth(image)[0, 0].numpy()
        row[0].imshow(image, cmap="gray" if image.ndim == 2 else None, aspect="auto")
        row[0].set_title(f"frame {i}", fontsize=9)
        row[1].imshow(inv, cmap="magma", aspect="auto")
        row[1].set_title("DepthNet inverse depth (prior's scale)", fontsize=9)
        for ax in row:
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return frames
