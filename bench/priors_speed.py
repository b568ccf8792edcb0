#!/usr/bin/env python3
"""Per-call time of the priors networks (DepthNet inverse depth, PoseNet relative pose) in fp32
and bf16, each in the channels-last layout Priors uses and in the plain (contiguous) one, in
fp32 and int8 on ONNX Runtime, fp32 on OpenVINO, and bf16 on OpenVINO where the CPU has it natively, as JSON:
medians over --calls calls after warm-up, the variants alternated --rounds times in one process,
so the ratios compare like with like. Also how far each one's outputs are from torch fp32's. Goal: >= 10 frames/s for the whole
SG-Init pipeline, of which the networks take about a fifth on 2 cores."""
import argparse
import json
import statistics
import time

import numpy as np
import torch

from sginit_ros.cpu_info import cpu_has_native_bf16, machine_summary
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.priors.shipped import DEMO_PRIORS
from sginit_ros.priors.api import Priors
from sginit_ros.priors.checkpoint import load_checkpoint


def _median_ms(fn, calls: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(calls):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--priors", default=str(DEMO_PRIORS), help="checkpoint (default: the shipped demo priors)")
    ap.add_argument("--calls", type=int, default=12)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    ckpt = load_checkpoint(args.priors)
    src = SyntheticSource("fast", frames=2, seed=1, size=(192, 640))
    images = [src[0].image, src[1].image]
    nets = {p: Priors(ckpt, precision=p) for p in ("fp32", "bf16")}
    nets.update({f"{p}_plain": Priors(ckpt, precision=p, channels_last=False) for p in ("fp32", "bf16")})
    nets["onnxruntime"] = Priors(ckpt, precision="fp32", runtime="onnxruntime")
    nets["onnxruntime_int8"] = Priors(ckpt, precision="int8", runtime="onnxruntime")
    nets["openvino"] = Priors(ckpt, precision="fp32", runtime="openvino")
    if cpu_has_native_bf16():  # (OpenVINO runs a bf16 request in fp32 where the CPU lacks it)
        nets["openvino_bf16"] = Priors(ckpt, precision="bf16", runtime="openvino")
    x = {p: [pri.prepare(im) for im in images] for p, pri in nets.items()}
    runs = {f"{p}_{n}": [] for p in nets for n in ("depth_ms", "pose_ms")}
    for _ in range(args.rounds):
        for p, pri in nets.items():
            runs[f"{p}_depth_ms"].append(_median_ms(lambda: pri.inv_depth(x[p][0]), args.calls))
            runs[f"{p}_pose_ms"].append(_median_ms(lambda: pri.relative_pose(x[p][0], x[p][1]), args.calls))
    result = {"priors": args.priors, "network_size": [ckpt.meta.height, ckpt.meta.width], "threads": args.threads,
              "cpu_has_native_bf16": cpu_has_native_bf16()}
    for key, values in runs.items():
        result[key] = round(statistics.median(values), 1)
        result[key + "_runs"] = [round(v, 1) for v in values]
    for n in ("depth", "pose"):
        result[f"{n}_speedup_bf16"] = round(result[f"fp32_{n}_ms"] / result[f"bf16_{n}_ms"], 2)
        for p in ("fp32", "bf16"):  # what the channels-last layout buys over the plain one
            result[f"{p}_{n}_speedup_channels_last"] = round(result[f"{p}_plain_{n}_ms"] / result[f"{p}_{n}_ms"], 2)
    for p in ("fp32", "bf16"):
        a, b = (nets[q].inv_depth(x[q][0]) for q in (p, f"{p}_plain"))
        result[f"{p}_plain_inv_depth_max_rel_diff"] = float(f"{float(((a - b).abs() / a).max()):.2e}")
    # against torch fp32 channels-last
    for rt in [r for r in ("onnxruntime", "onnxruntime_int8", "openvino", "openvino_bf16") if r in nets]:
        for n in ("depth", "pose"):
            result[f"{rt}_{n}_speedup_over_torch_fp32"] = round(result[f"fp32_{n}_ms"] / result[f"{rt}_{n}_ms"], 2)
        a, b = (nets[q].inv_depth(x[q][0]) for q in ("fp32", rt))
        result[f"{rt}_inv_depth_max_rel_diff"] = float(f"{float(((a - b).abs() / a).max()):.2e}")
        result[f"{rt}_inv_depth_median_rel_diff"] = float(f"{float(((a - b).abs() / a).median()):.2e}")
    a, b = (nets[p].inv_depth(x[p][0]) for p in ("fp32", "bf16"))
    result["bf16_inv_depth_median_rel_diff"] = round(float(((a - b).abs() / a).median()), 4)
    ta, tb = (nets[p].relative_pose(x[p][0], x[p][1])[0, :3, 3] for p in ("fp32", "bf16"))
    result["bf16_translation_rel_diff"] = round(float(np.linalg.norm(ta - tb) / max(np.linalg.norm(ta), 1e-12)), 4)
    result["machine"] = machine_summary()
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
