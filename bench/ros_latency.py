#!/usr/bin/env python3
"""vo_node over real DDS: image -> Odometry latency, throughput, drops and memory, as JSON.

This process plays the camera (a rendered synthetic drive, looped) and the
viewer; vo_node runs in its own process. Latency is the viewer's receive time
minus the image stamp (both wall clock, one machine). Rates: the nominal one
(10 Hz, KITTI) and an overload (2x). Memory: vo_node's RSS sampled through the
run, reported at 500 frames and at the end (2000 by default), so "flat" can be
judged. Without looping (--frames <= --drive-frames) it also scores against
ground truth (ATE-dagger in % of path) the Odometry stream itself (the poses as
published, before any later refinement) and the trajectory vo_node writes when
it stops (refined keyframes, the frames between interpolated): what a live run
at that rate ends with. #28's targets at 192x640 and 10 Hz: no drops, latency
median <= 50 ms and p95 <= 100 ms (frames_over_100ms at most 5 in 100), the
written trajectory within 1.25x of the offline run's ATE-dagger, bounded memory.
SGINIT_BENCH_NODE_LOG=PREFIX keeps vo_node's log per rate.

  .venv/bin/python bench/ros_latency.py --frames 2000 --rates 10 20
  .venv/bin/python bench/ros_latency.py --frames 300 --drive-frames 300 --param background_mapping:=false
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sginit_ros.cpu_info import machine_summary
from sginit_ros.ros.inputs import GATE_REJECTIONS, STAMP_REJECTIONS


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _node_log(rate: float):
    """vo_node's log: SGINIT_BENCH_NODE_LOG=PREFIX keeps it as PREFIX_<rate>hz.log."""
    prefix = os.environ.get("SGINIT_BENCH_NODE_LOG")
    return open(f"{prefix}_{rate:g}hz.log" if prefix else os.devnull, "w")


def run_rate(frames, gt, K, rate: float, n_frames: int, size: str, domain: str, params: list[str]) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image

    h, w = (int(v) for v in size.split("x"))
    env = dict(os.environ, ROS_DOMAIN_ID=domain, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    vo = subprocess.Popen([str(Path(sys.executable).parent / "vo_node"), "--ros-args",
                           "-p", f"frontend.image_height:={h}", "-p", f"frontend.image_width:={w}",
                           "-p", "output.trajectory_dir:=" + (out_dir := tempfile.mkdtemp(prefix="sginit_bench_"))]
                          + [a for p in params for a in ("-p", p)],
                          env=env, stdout=subprocess.DEVNULL, stderr=_node_log(rate))
    os.environ.update(ROS_DOMAIN_ID=domain, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    rclpy.init()
    node = rclpy.create_node("sginit_bench_camera")
    img_pub = node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
    info_pub = node.create_publisher(CameraInfo, "/camera/camera_info", 10)
    latencies, diag, poses, sent, backlog = [], {}, [], {}, []

    def on_odom(msg):
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        latencies.append(1000 * (time.time() - stamp))
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        poses.append((sent.get((msg.header.stamp.sec, msg.header.stamp.nanosec)), [p.x, p.y, p.z, q.x, q.y, q.z, q.w]))

    def on_diag(arr):
        for st in arr.status:
            if st.name.startswith("sginit_ros"):
                diag.update({kv.key: kv.value for kv in st.values})
                backlog.append(int(diag.get("mapper_backlog", -1)))  # (1 Hz: how far the mapper fell behind)

    node.create_subscription(Odometry, "/vo_node/odometry", on_odom, 100)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    deadline = time.monotonic() + 30
    while (img_pub.get_subscription_count() == 0 or info_pub.get_subscription_count() == 0) \
            and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    info = CameraInfo(height=frames[0].shape[0], width=frames[0].shape[1])
    info.k = [float(v) for v in K.ravel()]
    info_pub.publish(info)  # (reliable: vo_node has a calibration before the first image, which it would
    # refuse otherwise when that image's own camera_info, on the other topic, came in after it)
    settle = time.monotonic() + 1.0  # (a match seen here may not be complete on vo_node's side yet: the
    while time.monotonic() < settle:  # first best-effort frames were lost, and a run then differs from offline)
        rclpy.spin_once(node, timeout_sec=0.05)
    rss = {}
    t0 = time.monotonic()
    for k in range(n_frames):
        while time.monotonic() < t0 + k / rate:
            rclpy.spin_once(node, timeout_sec=0.001)
        now = time.time()
        img = Image(height=info.height, width=info.width, encoding="rgb8", is_bigendian=0, step=info.width * 3)
        img.header.stamp.sec, img.header.stamp.nanosec = int(now), int((now % 1) * 1e9)
        sent[(img.header.stamp.sec, img.header.stamp.nanosec)] = k
        img.header.frame_id = "camera"
        info.header = img.header
        info_pub.publish(info)
        img.data = frames[k % len(frames)].tobytes()
        img_pub.publish(img)
        if (k + 1) in (100, 500, 1000, n_frames) or (k + 1) % 250 == 0:
            rss[k + 1] = round(rss_mb(vo.pid), 1)
    elapsed = time.monotonic() - t0
    end = time.monotonic() + 10
    while time.monotonic() < end and len(latencies) + int(diag.get("queue_drops", 0)) < n_frames:
        rclpy.spin_once(node, timeout_sec=0.05)
    end = time.monotonic() + 1.5  # one more /diagnostics (1 Hz) after the last frame
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    vo.send_signal(2)
    try:
        vo.wait(60)
    except subprocess.TimeoutExpired:
        vo.kill()
    node.destroy_node()
    rclpy.shutdown()
    lat = np.array(latencies) if latencies else np.array([np.nan])
    live_ate, final = None, {}
    if gt is not None and n_frames <= len(frames) and len(poses) > 10:  # (a looped drive has no single truth)
        from sginit_ros.data.trajectory_io import tum_rows_to_matrices

        known = [(k, row) for k, row in poses if k is not None]
        live_ate = _ate_pct(gt[[k for k, _ in known]], tum_rows_to_matrices(np.array([row for _, row in known])))
        final = _final_trajectory_score(out_dir, sent, gt)
    blocks = [round(float(np.median(lat[i:i + 1000])), 1) for i in range(0, len(latencies), 1000)]
    return {"rate_hz": rate, "frames_sent": n_frames, "odometry_received": len(latencies),
            "latency_ms_median_per_1000": blocks,
            "images_received": int(diag.get("images", -1)),  # (sent - this: lost in transport, best effort)
            "images_refused": _refusals(diag),
            "drops": int(diag.get("queue_drops", -1)), "processed_fps": float(diag.get("fps", "nan")),
            "output_fps": round(len(latencies) / elapsed, 2), "latency_ms_median": round(float(np.median(lat)), 1),
            "latency_ms_p95": round(float(np.percentile(lat, 95)), 1),
            "frames_over_100ms": int((lat > 100).sum()),  # (p95 <= 100 ms allows 5 in 100)
            "latency_ms_by_frame_first_30": [round(float(v)) for v in lat[:30]], "vo_node_rss_mb": rss,
            "odometry_ate_sim3_pct_of_path": live_ate, **final,
            "keyframes": int(diag.get("keyframes", -1)), "mapper_backlog_max": max(backlog, default=-1),
            "tracker_resets": int(diag.get("worker_resets", -1)),
            "mapping_wait_lifted": int(diag.get("worker_mapping_wait_lifted", -1)),  # (the node fell behind)
            "engine_errors": int(diag.get("worker_engine_errors", -1)), "vo_node_exit": vo.returncode}


def _refusals(diag: dict) -> dict:
    """vo_node's refusal counters that are not zero (its input gate's, and its worker's stamp screen's)."""
    counts = {k: diag.get(k, 0) for k in GATE_REJECTIONS} | {k: diag.get(f"worker_{k}", 0) for k in STAMP_REJECTIONS}
    return {k: int(v) for k, v in counts.items() if int(v)}


def _ate_pct(gt: np.ndarray, est: np.ndarray) -> float:
    from sginit_ros.eval.trajectory_metrics import trajectory_errors

    err = trajectory_errors(gt, est)
    return round(100 * err["ate_sim3"] / err["path_length_m"], 3)


def _final_trajectory_score(out_dir: str, sent: dict, gt: np.ndarray) -> dict:
    """ATE-dagger of the TUM file vo_node wrote at shutdown; its stamps are the images' (to the
    nanosecond in the file's 9 decimals), so each row maps back to the frame sent with it."""
    from sginit_ros.data.trajectory_io import read_tum

    files = sorted(Path(out_dir).rglob("*_tum.txt"))  # (vo_node writes a folder per save)
    if not files:
        return {"trajectory_written": False}
    stamps, poses = read_tum(files[-1])
    sent_s, sent_k = (np.array(v) for v in zip(*sorted((sec + nsec * 1e-9, k) for (sec, nsec), k in sent.items())))
    right = np.clip(np.searchsorted(sent_s, stamps), 1, len(sent_s) - 1)
    nearest = np.where(np.abs(sent_s[right - 1] - stamps) < np.abs(sent_s[right] - stamps), right - 1, right)
    rows = np.flatnonzero(np.abs(sent_s[nearest] - stamps) < 1e-4)  # (frames are sent >= 1 ms apart)
    ks = sent_k[nearest[rows]]
    if len(ks) < 10:
        return {"trajectory_written": True, "trajectory_frames": len(ks)}
    return {"trajectory_written": True, "trajectory_frames": len(ks),
            "trajectory_ate_sim3_pct_of_path": _ate_pct(gt[ks], poses[rows])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=2000, help="frames streamed per rate")
    ap.add_argument("--rates", type=float, nargs="+", default=[10.0, 20.0])
    ap.add_argument("--size", default="192x640")
    ap.add_argument("--drive-frames", type=int, default=200, help="rendered frames, looped")
    ap.add_argument("--preset", default="urban", help="synthetic drive: urban, fast, turns, ...")
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--domain", default="91")
    ap.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                    help="extra vo_node parameter, e.g. background_mapping:=false (repeatable)")
    args = ap.parse_args()
    from sginit_ros.data.synthetic import SyntheticSource

    h, w = (int(v) for v in args.size.split("x"))
    src = SyntheticSource(args.preset, frames=args.drive_frames, seed=args.seed, size=(h, w))
    frames = [src[i].image for i in range(len(src))]
    result = {"size": args.size, "drive": f"{args.preset} seed {args.seed}", "params": args.param,
              "runs": [run_rate(frames, src.gt_poses, src.K, r, args.frames, args.size, args.domain, args.param) for r in args.rates]}
    result["engine"] = node_engine(h, w, args.param)
    result["machine"] = machine_summary()
    print(json.dumps(result, indent=2))


def node_engine(h: int, w: int, params: list[str]) -> dict:
    """The settings vo_node resolves for these parameters (it logs the same at start)."""
    import yaml

    from sginit_ros.config import SginitConfig, from_flat
    from sginit_ros.modes import engine_summary, resolve_auto
    from sginit_ros.ros.vo_node import node_runtime

    flat = {"frontend.image_height": h, "frontend.image_width": w}
    for p in params:
        name, _, value = p.partition(":=")
        flat[name] = yaml.safe_load(value)  # (ROS reads a parameter's value as YAML)
    cfg = from_flat(flat, base=SginitConfig())
    return engine_summary(resolve_auto(cfg, node_runtime(cfg)))


if __name__ == "__main__":
    main()
