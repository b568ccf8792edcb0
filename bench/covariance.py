#!/usr/bin/env python3
"""Does the published covariance hold the actual error? As JSON: per drive and per preset, the
share of tracked frames whose position error (the online pose, as Odometry publishes it, after a
Sim(3) alignment of the whole online trajectory to ground truth) lies inside the 2-sigma
ellipsoid of its covariance (Mahalanobis distance <= 2 in 3-D; a calibrated Gaussian gives
0.74), for one or more settings of the covariance's sigmas (frontend/covariance.py).

  .venv/bin/python bench/covariance.py --presets urban fast turns --seeds 1 2 3
  .venv/bin/python bench/covariance.py --seeds 4 5 6 --sigmas 1,0.02,0.2 1,0.005,0.2,0.1
"""
import argparse
import json
import statistics

import numpy as np

from sginit_ros.config import SginitConfig, from_flat
from sginit_ros.cpu_info import machine_summary
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.engine import build_vo
from sginit_ros.frontend import covariance as cov

INSIDE = 4.0  # Mahalanobis distance squared of the 2-sigma ellipsoid


def coverage(results, gt: np.ndarray) -> dict:
    """Share of tracked frames inside the 2-sigma ellipsoid, and the median Mahalanobis distance."""
    from evo.core.geometry import umeyama_alignment

    rows = [(n, r) for n, r in enumerate(results) if r.covariance is not None and r.status.value == "tracking"]
    est = np.array([r.T_world_cam[:3, 3] for r in results])
    R, t, s = umeyama_alignment(est.T, gt[:, :3, 3].T, True)
    d2 = []
    for n, r in rows:
        c = cov.ros_pose_covariance(r.T_world_cam, r.covariance)[:3, :3]
        e = gt[n, :3, 3] - (s * R @ est[n] + t)
        c_aligned = s * s * R @ c @ R.T
        d2.append(float(e @ np.linalg.solve(c_aligned + 1e-18 * np.eye(3), e)))
    d2 = np.array(d2)
    return {"frames": len(d2), "inside_2sigma": round(float((d2 <= INSIDE).mean()), 3) if len(d2) else None,
            "median_mahalanobis": round(float(np.sqrt(np.median(d2))), 3) if len(d2) else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["urban", "fast", "turns"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--size", default="192x640")
    ap.add_argument("--sigmas", nargs="+", default=None, metavar="FLOW,SCALE,HEADING[,TURN]",
                    help="covariance_flow_sigma_px,covariance_scale_sigma,covariance_heading_sigma"
                         "[,covariance_scale_turn_sigma] settings (default: the config's)")
    args = ap.parse_args()
    h, w = (int(v) for v in args.size.split("x"))
    fe = SginitConfig().frontend
    names = ("covariance_flow_sigma_px", "covariance_scale_sigma", "covariance_heading_sigma",
             "covariance_scale_turn_sigma")
    given = args.sigmas or [",".join(f"{getattr(fe, n):g}" for n in names)]
    settings = [tuple(float(v) for v in s.split(",")) for s in given]
    if any(len(s) not in (3, 4) for s in settings):
        ap.error("--sigmas takes FLOW,SCALE,HEADING[,TURN] settings")
    keys = [",".join(f"{v:g}" for v in s) for s in settings]
    runs = []
    for preset in args.presets:
        for seed in args.seeds:
            src = SyntheticSource(preset, frames=args.frames, seed=seed, size=(h, w))
            frames = list(src)
            row = {"drive": f"{preset}/{seed}"}
            for key, values in zip(keys, settings):
                flat = {"frontend.image_height": h, "frontend.image_width": w}
                flat.update({f"frontend.{n}": v for n, v in zip(names, values)})
                vo = build_vo(from_flat(flat, base=SginitConfig()))
                results = [vo.track(f) for f in frames]
                row[key] = coverage(results, src.gt_poses)
            runs.append(row)
            print(json.dumps(row), flush=True)
    summary = {key: {p: statistics.median(r[key]["inside_2sigma"] for r in runs if r["drive"].startswith(p + "/"))
                     for p in args.presets} for key in keys}
    print(json.dumps({"machine": machine_summary(), "frames": args.frames, "size": args.size,
                      "inside_2sigma_median_by_preset": summary, "runs": runs}, indent=2))


if __name__ == "__main__":
    main()
