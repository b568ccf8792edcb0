"""`sginit bench --suite NAME`: the paper's ablation (Tables I, IV, V) on our
benchmarks: every initialisation mode on held-out synthetic drives (and
../shared/data/kitti_seq_a), for one or more priors checkpoints.

Frames are rendered once per drive and reused by every mode, so `fps` is the
VO's own speed (prior inference included), not the renderer's."""
from __future__ import annotations

import statistics
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from sginit_ros.config import SginitConfig
from sginit_ros.data.frame import DataError
from sginit_ros.data.synth.presets import PRESETS
from sginit_ros.modes import INIT_MODES, MODE_NAMES

FAILURE_PCT = 5.0  # ATE-dagger above this % of the path length counts as a failure
KITTI_SEQ_A = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti_seq_a"


@dataclass(frozen=True)
class Suite:
    presets: tuple[str, ...]
    seeds: tuple[int, ...]  # held out: the demo priors train on seeds 100 and 101
    frames: int
    modes: tuple[str, ...]
    kitti: bool


SUITES = {
    "quick": Suite(("urban", "fast", "turns"), (1,), 60, ("default", "sginit", "posenet_only"), False),
    "paper": Suite(tuple(PRESETS), (1, 2, 3), 100, MODE_NAMES, True),
}


def with_modes(suite: Suite, modes) -> Suite:
    """The suite restricted to `modes` (in MODE_NAMES' order; empty or None: unchanged), e.g.
    to add one checkpoint's rows to a table without rerunning the prior-free modes."""
    if not modes:
        return suite
    unknown = sorted(set(modes) - set(MODE_NAMES))
    if unknown:
        raise DataError(f"unknown init mode(s) {', '.join(unknown)}; choose from {', '.join(MODE_NAMES)}")
    return replace(suite, modes=tuple(m for m in MODE_NAMES if m in set(modes)))


def with_seeds(suite: Suite, seeds) -> Suite:
    """The suite on other seeds (e.g. a block never used to choose a setting); empty: unchanged."""
    return replace(suite, seeds=tuple(seeds)) if seeds else suite


class _Frames:
    """A rendered drive held in memory with its ground truth."""

    def __init__(self, name: str, frames: list, gt_poses: np.ndarray):
        self.name, self.frames, self.gt_poses = name, frames, gt_poses

    def __iter__(self):
        return iter(self.frames)


def _drives(suite: Suite, size: tuple[int, int], progress=None, kitti: Path | None = None):
    from sginit_ros.data.synthetic import SyntheticSource

    for preset in suite.presets:
        for seed in suite.seeds:
            src = SyntheticSource(preset, frames=suite.frames, seed=seed, size=size)
            frames = list(src)
            if progress:
                progress(f"rendered {preset}/{seed}")
            yield _Frames(f"{preset}/{seed}", frames, src.gt_poses)
    if suite.kitti:
        kitti = Path(kitti or KITTI_SEQ_A)
        if not kitti.is_dir():
            raise DataError(f"{kitti} not found (the paper suite includes kitti_seq_a; --kitti names it)")
        from sginit_ros.data.sources import open_source

        src = open_source(kitti)
        yield _Frames("kitti_seq_a", list(src), src.gt_poses)


def _run_one(drive: _Frames, cfg: SginitConfig, priors) -> dict:
    """One mode on one drive, run as `sginit run` runs it (final global BA included when
    the config asks for it); fps counts the final optimisation too."""
    from sginit_ros.engine import build_vo
    from sginit_ros.eval.trajectory_metrics import trajectory_errors
    from sginit_ros.pipeline import run_vo

    vo, traj, timing, statuses = run_vo(drive, cfg, vo=build_vo(cfg, priors))
    lost = statuses.get("lost", 0)
    err = trajectory_errors(drive.gt_poses, traj.T_world_cam)
    pct = 100 * err["ate_sim3"] / max(err["path_length_m"], 1e-9)
    return {"ate": round(err["ate"], 4), "ate_sim3": round(err["ate_sim3"], 4), "ate_sim3_pct": round(pct, 3),
            # what is left of ATE-dagger with the true step lengths: the rest is scale drift
            "ate_sim3_true_step_lengths": round(err["ate_sim3_true_step_lengths"], 4),
            "lost_frames": int(lost), "failed": bool(pct > FAILURE_PCT or lost > 0),
            "fps": round(timing["fps_end_to_end"], 2)}


def run_suite(suite: Suite, priors: dict[str, str], cfg: SginitConfig | None = None, progress=None,
              on_row=None, kitti: Path | None = None) -> list[dict]:
    """Rows (sequence, mode, priors label, metrics). Modes that need priors run
    once per checkpoint (none given: the shipped default, labelled 'shipped'); the prior-free
    modes run once. on_row(rows) after each run
    (so an interrupted hour-long suite keeps what it measured). kitti: the kitti_seq_a folder."""
    from sginit_ros.engine import set_engine_threads
    from sginit_ros.modes import resolve_auto
    from sginit_ros.priors.api import Priors
    from sginit_ros.priors.shipped import DEFAULT_PRIORS

    cfg = cfg or SginitConfig()
    resolved = resolve_auto(cfg)  # (each run resolves its mode's own frontend values)
    set_engine_threads(resolved)  # as `sginit run`
    needs = [m for m in suite.modes if INIT_MODES[m].needs_priors]
    if needs and not priors:
        priors = {"shipped": str(DEFAULT_PRIORS)}
    loaded = {label: Priors.from_file(path, cfg.device, resolved.init.priors_precision, resolved.init.priors_runtime)
              for label, path in priors.items()}
    size = (cfg.frontend.image_height, cfg.frontend.image_width)
    rows = []
    for drive in _drives(suite, size, progress, kitti):
        for mode in suite.modes:
            for label, pri in (loaded.items() if INIT_MODES[mode].needs_priors else [("-", None)]):
                run_cfg = replace(cfg, init=replace(cfg.init, mode=mode))
                rows.append({"sequence": drive.name, "mode": mode, "priors": label, **_run_one(drive, run_cfg, pri)})
                if on_row:
                    on_row(rows)
                if progress:
                    r = rows[-1]
                    progress(f"{drive.name} {mode} {label}: ATE-dagger {r['ate_sim3']} m ({r['ate_sim3_pct']}%)")
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    """One row per (group, mode, priors): medians over seeds, failure counts."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["sequence"].split("/")[0], r["mode"], r["priors"]), []).append(r)
    out = []
    for (group, mode, label), rs in groups.items():
        out.append({"group": group, "mode": mode, "priors": label, "runs": len(rs),
                    "ate": round(statistics.median(r["ate"] for r in rs), 3),
                    "ate_sim3": round(statistics.median(r["ate_sim3"] for r in rs), 3),
                    "ate_sim3_pct": round(statistics.median(r["ate_sim3_pct"] for r in rs), 2),
                    "ate_sim3_true_step_lengths": round(
                        statistics.median(r["ate_sim3_true_step_lengths"] for r in rs), 3),
                    "failures": sum(r["failed"] for r in rs),
                    "fps": round(statistics.median(r["fps"] for r in rs), 1)})
    return out


def markdown_table(summary: list[dict]) -> str:
    # "ATE† true steps": ATE† with the ground truth's step lengths (what is left without scale drift)
    lines = ["| sequence | mode | priors | runs | ATE (m) | ATE† (m) | ATE† % path | ATE† true steps (m) | failures "
             "| fps |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for s in summary:
        lines.append(f"| {s['group']} | {s['mode']} | {s['priors']} | {s['runs']} | {s['ate']} | {s['ate_sim3']} | "
                     f"{s['ate_sim3_pct']} | {s['ate_sim3_true_step_lengths']} | {s['failures']} | {s['fps']} |")
    return "\n".join(lines) + "\n"
