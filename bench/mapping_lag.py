#!/usr/bin/env python3
"""What a mapper that lags behind the tracker does to accuracy, without the timing noise of a live
run: the engine with background mapping on, driven in one thread with a fixed schedule, as JSON
(ATE-dagger per drive against the in-line run on the same drive).

Schedules (one per run, all on the same drives):
  inline      map_pending() after every keyframe (what `sginit run` does)
  every:B     the mapper is called once B keyframes wait, and then until none waits
  lag:L       after each frame, the oldest keyframe is mapped while more than L wait (L=1: every
              keyframe is made against an unoptimised predecessor, the pattern of a mapper that
              just keeps up)
  hold:W      lag:1, but the warm-up's optimisation is written back only after W more keyframes
              (planned when the warm-up is complete, as a mapper thread does while the tracker goes
              on: the pattern of a live run's first second)
frontend.max_pending_keyframes decides whether waiting keyframes are mapped one per round or
together; --param sets it (and any other config value) for every schedule.

  .venv/bin/python bench/mapping_lag.py --presets fast turns urban --seeds 1 2 3 \\
      --schedules inline every:2 lag:1 --param frontend.max_pending_keyframes=3
  .venv/bin/sginit synth --out D --preset fast --seed 1 && .venv/bin/python bench/mapping_lag.py --input D
"""
import argparse
import json
import statistics
import sys

from sginit_ros.config import SginitConfig, from_flat, with_global_ba
from sginit_ros.cpu_info import machine_summary
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.engine import build_vo, set_engine_threads
from sginit_ros.eval.trajectory_metrics import trajectory_errors
from sginit_ros.modes import engine_summary, resolve_auto


def parse_schedule(text: str) -> tuple[str, int]:
    kind, _, n = text.partition(":")
    if kind == "inline" and not n:
        return kind, 0
    if kind in ("every", "lag", "hold") and n.isdigit() and int(n) >= 1:
        return kind, int(n)
    raise argparse.ArgumentTypeError(f"schedule must be inline, every:B, lag:L or hold:W (B, L, W >= 1), got {text!r}")


def parse_value(text: str):
    """A --param value: a number or true/false, else the text itself."""
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    try:
        return json.loads(text)
    except ValueError:
        return text


def run_schedule(cfg, frames, gt, schedule: tuple[str, int]) -> dict:
    kind, n = schedule
    vo = build_vo(cfg, background_mapping=kind != "inline")
    warmup = None  # hold:W: (the warm-up's job, its result, the active keyframe count to write it back at)
    for frame in frames:
        vo.track(frame)
        graph = vo.graph
        if kind == "every" and (len(graph.pending) >= n or not graph.initialized):
            vo.map_all()
        elif kind == "hold" and not graph.initialized:
            if warmup is None and vo.has_pending:
                job = vo.mapper.plan(vo.K_ba)
                warmup = (job, vo.mapper.optimize(job), len(graph.active) + n)
            elif warmup is not None and len(graph.active) >= warmup[2]:
                vo.mapper.apply(*warmup[:2])
        elif kind in ("lag", "hold"):
            lag = n if kind == "lag" else 1
            while (not graph.initialized and vo.has_pending) or len(graph.pending) > lag:
                if not vo.map_pending():
                    break
    traj = vo.finish()
    err = trajectory_errors(gt, traj.T_world_cam)
    return {"ate_sim3": round(err["ate_sim3"], 4), "keyframes": int(traj.is_keyframe.sum()),
            "mapping_runs": vo.mapping_runs}


def config_values(ap: argparse.ArgumentParser, args) -> dict:
    """The flat config of --init and the --param NAME=VALUE items (an ill-formed item: ap.error)."""
    flat = {"init.mode": args.init}
    for item in args.param:
        name, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--param takes NAME=VALUE, got {item!r}")
        flat[name] = parse_value(value)
    return flat


def sources(args):
    """(label, source with gt_poses) per drive: the --input folders, else the rendered presets x seeds."""
    if args.input:
        from sginit_ros.data.sources import open_source

        for path in args.input:
            src = open_source(path)
            if getattr(src, "gt_poses", None) is None:
                raise SystemExit(f"mapping_lag.py: {path} has no ground-truth poses")
            yield path, src
        return
    for preset in args.presets:
        for seed in args.seeds:
            yield f"{preset} {seed}", SyntheticSource(preset, frames=args.frames, seed=seed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--presets", nargs="+", default=["fast", "turns", "urban"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--input", nargs="+", default=[], metavar="DIR",
                    help="recorded drives with ground truth (e.g. `sginit synth --out DIR` folders) instead of "
                         "rendering --presets x --seeds in memory")
    ap.add_argument("--init", default="sginit", help="init mode (default sginit)")
    ap.add_argument("--schedules", nargs="+", type=parse_schedule, default=[("inline", 0), ("lag", 1)],
                    metavar="SCHEDULE", help="inline, every:B, lag:L, hold:W (default: inline lag:1)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="a config value for every run, e.g. frontend.max_pending_keyframes=3 (repeatable)")
    args = ap.parse_args()
    flat = config_values(ap, args)
    cfg = resolve_auto(with_global_ba(from_flat(flat, base=SginitConfig()), "none"))
    set_engine_threads(cfg)  # (as `sginit run`: --param engine_threads=N takes effect)
    names = [kind if kind == "inline" else f"{kind}:{n}" for kind, n in args.schedules]
    drives, per_schedule = [], {name: [] for name in names}
    for label, src in sources(args):
        frames = list(src)
        row = {"drive": label}
        for name, schedule in zip(names, args.schedules):
            row[name] = run_schedule(cfg, frames, src.gt_poses, schedule)
            per_schedule[name].append(row[name]["ate_sim3"])
            print(f"{label} {name}: ATE-dagger {row[name]['ate_sim3']} m", file=sys.stderr, flush=True)
        drives.append(row)
    print(json.dumps({"machine": machine_summary(), "engine": engine_summary(cfg), "params": flat, "drives": drives,
                      "median_ate_sim3": {k: statistics.median(v) for k, v in per_schedule.items()}}, indent=1))


if __name__ == "__main__":
    main()
