"""`vo_node`: the rclpy node (`ros2 run sginit_ros vo_node`).

Callbacks convert and enqueue; a worker thread (ros/worker.py) owns the
VisualOdometry; ros/outputs.py publishes; ros/replay.py feeds a bag instead
of subscriptions when replay_bag is set.
"""
from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

from sginit_ros.config import ConfigError, SginitConfig, flatten

USAGE = """usage: vo_node [--help] [--ros-args ...]

Monocular dense visual odometry node (sginit_ros).

Subscribes:  input.image_topic (sensor_msgs/Image, or CompressedImage when
             input.compressed; SensorData QoS), input.camera_info_topic
             (sensor_msgs/CameraInfo). Not used when replay_bag is set.
Publishes:   ~/odometry (nav_msgs/Odometry, every processed frame, stamped
             with the image stamp; twist from consecutive poses; covariance
             from the estimate: the pose's in the odom frame, the twist's in
             the child frame, 1e3 diagonal while initialising or lost; map
             units, no metric scale), ~/path (nav_msgs/Path of refined
             keyframe poses, at most output.path_max_length), ~/keyframe_depth
             (sensor_msgs/Image 32FC1 at the BA grid, NaN = no depth),
             /diagnostics, /tf when tf2_msgs is importable, /clock in replay
             mode; with foxglove.enabled a Foxglove live view on
             ws://foxglove.host:foxglove.port (loopback by default).
Services:    ~/reset (std_srvs/Trigger), ~/save_trajectory (std_srvs/Trigger:
             TUM and KITTI files in a new folder in output.trajectory_dir;
             refined first with frontend.final_global_ba, as at shutdown; in
             metres with scale.camera_height_m, which the live topics ignore).
Frames:      odom_frame -> base_frame (if set, via base_from_camera = T_base_cam)
             or the camera frame (frames.camera_frame, else the image frame_id).

Parameters (ROS names; defaults as in share/sginit_ros/config/params.yaml):
{params}

Examples:
  ros2 run sginit_ros vo_node --ros-args --params-file config/params.yaml
  ros2 run sginit_ros vo_node --ros-args -p input.image_topic:=/cam/image_raw
  ros2 run sginit_ros vo_node --ros-args -p replay_bag:=kitti.bag -p record_out:=out.bag
"""

MEMORY_TRIM_PERIOD_S = 5.0
SERVICE_TIMEOUT_S = 30.0


def usage() -> str:
    rows = "\n".join(f"  {k:<28} {v!r}" for k, v in flatten(SginitConfig()).items())
    return USAGE.format(params=rows)


def save_trajectory_files(trajectory, root: str | Path) -> list[str]:
    """TUM and KITTI files in a new timestamped folder under root (results.py's rule: root/latest
    points at it); never overwrites anything."""
    from sginit_ros.data.trajectory_io import write_trajectory
    from sginit_ros.results import new_results_folder

    folder = new_results_folder(root, "trajectory")
    tum, kitti = folder / "trajectory_tum.txt", folder / "trajectory_kitti.txt"
    write_trajectory(tum, kitti, trajectory.stamps_ns, trajectory.T_world_cam)
    return [str(tum), str(kitti)]


def refined_trajectory(vo, camera_height_m: float = 0.0, skip: int = 0, log=None):
    """The trajectory to write: with frontend.final_global_ba, refined by the global BA over what it can
    still reach first (tracking waits meanwhile); else the window's. camera_height_m > 0: in metres by
    the road plane of the keyframes that still hold depth (pipeline.to_metres; `skip`: the warm-up's)."""
    vo.refine_globally()  # (a no-op without frontend.final_global_ba)
    trajectory = vo.finish()
    if camera_height_m > 0 and len(trajectory.stamps_ns):
        from sginit_ros.pipeline import to_metres

        found = to_metres(vo, trajectory, vo.keyframe_depths(), camera_height_m, skip, log)
        if log and found["metres_per_map_unit"] is not None:
            log(f"metric scale {found['metres_per_map_unit']:.4g} m per map unit from {found['keyframes']} "
                f"keyframes' road plane ({found['refined_keyframes']} refined from their images)")
    return trajectory


class _Yield:
    """An awaitable that hands control back to the executor once."""

    def __await__(self):
        yield


async def _worker_result(future, timeout: float):
    """The result of a VoWorker.call_soon future, awaited inside an executor task: the
    executor resumes the task once per wait cycle (<= 0.1 s, or at the next message)."""
    deadline = time.monotonic() + timeout
    while not future.done():
        if time.monotonic() > deadline:
            raise TimeoutError(f"the VO worker did not answer within {timeout:.0f} s")
        await _Yield()
    return future.result()


def node_runtime(cfg: SginitConfig) -> str:
    """How the node runs (modes.resolve_auto's runtimes): a replay at full speed processes every
    frame in line, as `sginit run` does; live input and a paced replay run as a live camera."""
    from sginit_ros.modes import NODE_LIVE, NODE_REPLAY

    return NODE_REPLAY if cfg.replay_bag and cfg.replay_rate == 0 else NODE_LIVE


def _make_node_class():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image
    from std_srvs.srv import Trigger

    from sginit_ros.allocator import release_free_memory
    from sginit_ros.engine import build_vo, load_priors, set_engine_threads
    from sginit_ros.modes import NODE_LIVE, init_mode, resolve_auto
    from sginit_ros.ros.inputs import InputGate
    from sginit_ros.ros.outputs import OutputPublisher
    from sginit_ros.ros.params import declare_config
    from sginit_ros.ros.worker import FrameItem, VoWorker

    class VoNode(Node):
        def __init__(self, **kwargs):
            super().__init__("vo_node", **kwargs)
            declared: SginitConfig = declare_config(self)
            live = node_runtime(declared) == NODE_LIVE
            self.cfg = cfg = resolve_auto(declared, node_runtime(declared))
            set_engine_threads(cfg)
            import torch

            fe = cfg.frontend
            self.get_logger().info(f"engine: init {cfg.init.mode}, {torch.get_num_threads()} torch thread(s), "
                                   f"{fe.flow_threads} DIS thread(s), on {cfg.device}")
            if cfg.scale.camera_height_m > 0:
                self.get_logger().info(f"scale.camera_height_m {cfg.scale.camera_height_m:g}: the trajectory written "
                                       "on ~/save_trajectory and at shutdown is in metres; live topics stay in map units")
            if init_mode(cfg.init.mode).bundle_adjustment:
                self.get_logger().info(f"engine: motion filter DIS {fe.motion_filter_preset} (frontend."
                                       f"motion_filter_preset {declared.frontend.motion_filter_preset}), scale anchor "
                                       f"gain {fe.scale_anchor_gain:g}")
            pipelined = cfg.frontend.mapping_schedule == "pipelined"
            if cfg.background_mapping or pipelined:
                # The tracking thread re-takes the GIL after every torch / OpenCV call; with the
                # mapper busy in Python it waited up to the 5 ms switch interval each time.
                sys.setswitchinterval(0.001)
            self.priors = load_priors(cfg)  # once, not per reset (None without priors)
            # (pipelined mapping is its own schedule, the batch run's: background mapping is the other)
            background = cfg.background_mapping and live and not pipelined

            def make_vo():  # bounded memory live: a retired keyframe keeps its pose only
                return build_vo(cfg, self.priors, background_mapping=background, keep_retired_depth=False)

            make_vo()  # fail now, with the config error, not in the worker
            self.done = threading.Event()  # set when a replay has ended
            self.gate = InputGate(self.cfg.frames.camera_frame, self.get_logger().warning)
            self._latency_ms: list[float] = []
            self._status = "waiting for camera_info"
            self._FrameItem = FrameItem
            self.recorder = None
            if self.cfg.record_out:
                from sginit_ros.ros.recorder import OutputBag

                self.recorder = OutputBag(self.cfg.record_out)
            replay = bool(self.cfg.replay_bag)
            self.view = None
            if cfg.foxglove.enabled:
                from sginit_ros.viewer import FoxgloveView

                self.view = FoxgloveView(cfg.foxglove.host, cfg.foxglove.port, cfg.frames.odom_frame)
                self.get_logger().info(f"Foxglove view on ws://{cfg.foxglove.host}:{self.view.port}")
            self.outputs = OutputPublisher(self, self.cfg, self.recorder, map_in_background=background or pipelined,
                                           view=self.view)
            self.worker = VoWorker(make_vo, self._on_output, self.get_logger().warning, live=live,
                                   queue_size=self.cfg.input.queue_size, background_mapping=background,
                                   warmup_queue_size=self.cfg.input.warmup_queue_size,
                                   on_mapped=self.outputs.publish_map, max_stamp_jump_s=self.cfg.input.max_stamp_jump_s)
            self.live = live
            # (coroutines: while they wait for the worker, the executor goes on taking images)
            self.create_service(Trigger, "~/reset", self._srv_reset)
            self.create_service(Trigger, "~/save_trajectory", self._srv_save)
            self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
            self.create_timer(1.0, self._publish_diagnostics)
            # freed frame buffers stay in glibc's heap holes otherwise: RSS crept up in long runs
            self.create_timer(MEMORY_TRIM_PERIOD_S, release_free_memory)
            self.worker.start()
            self.replay = None
            if replay:
                self._start_replay()
            else:
                c = self.cfg.input
                msg_type = CompressedImage if c.compressed else Image
                self.create_subscription(msg_type, c.image_topic, self._on_image, qos_profile_sensor_data)
                self.create_subscription(CameraInfo, c.camera_info_topic, self._on_camera_info, 10)
                self.get_logger().info(f"listening on {c.image_topic} and {c.camera_info_topic}")

        # ---------------------------------------------------------------- input
        def _start_replay(self):
            from rosgraph_msgs.msg import Clock

            from sginit_ros.ros.inputs import DEFAULT_CAMERA_FRAME
            from sginit_ros.ros.outputs import stamp_msg
            from sginit_ros.data.sources import open_bag_for_replay
            from sginit_ros.ros.replay import BagReplay

            source = open_bag_for_replay(self.cfg.replay_bag, self.cfg.input.image_topic, self.get_logger().info)
            clock_pub = self.create_publisher(Clock, "/clock", 10)

            def publish_clock(ns):
                clock_pub.publish(Clock(clock=stamp_msg(ns)))

            self._status = "replaying"
            frame_id = self.cfg.frames.camera_frame or DEFAULT_CAMERA_FRAME
            self.replay = BagReplay(source, self.worker, self.cfg.replay_rate, frame_id, publish_clock,
                                    self.get_logger().warning, threading.Event())
            self.get_logger().info(f"replaying {len(source)} frames of {source.image_topic} from {self.cfg.replay_bag} "
                                   f"at {'full speed' if self.cfg.replay_rate == 0 else f'{self.cfg.replay_rate}x'}")
            self.replay.start()
            self.create_timer(0.2, self._check_replay_end)

        def _check_replay_end(self):
            if self.replay.finished.is_set() and not self.done.is_set() and self.worker.wait_idle(timeout=0.0):
                self.done.set()  # the bag is read and every frame processed: main() flushes and exits

        def _on_camera_info(self, msg: CameraInfo) -> None:
            try:
                self.gate.on_camera_info(msg)
            except Exception as exc:  # noqa: BLE001 - no message may end the node
                self.gate.reject("internal_error", f"camera_info could not be handled: {exc!r}")

        def _on_image(self, msg) -> None:
            c = self.cfg.input
            try:
                accepted = self.gate.on_image(msg, c.image_topic, c.camera_info_topic)
            except Exception as exc:  # noqa: BLE001 - no message may end the node
                self.gate.reject("internal_error", f"image could not be handled: {exc!r}")
                return
            if accepted is not None:
                frame, frame_id = accepted
                self.worker.submit(self._FrameItem(frame, frame_id, time.monotonic_ns()))

        # ---------------------------------------------------------------- output
        def _on_output(self, output) -> None:
            if output.reset_reason:
                self.outputs.reset()
            self.outputs.publish(output, self.worker.vo)
            self._latency_ms.append(output.latency_ms)
            del self._latency_ms[:-100]
            self._status = output.result.status.value

        async def _srv_reset(self, request, response):
            try:
                await _worker_result(self.worker.reset_soon("~/reset service"), SERVICE_TIMEOUT_S)
                self.outputs.reset()
                response.success, response.message = True, "tracker reset"
            except (TimeoutError, RuntimeError) as exc:
                response.success, response.message = False, str(exc)
            return response

        def _trajectory_to_write(self, vo):
            return refined_trajectory(vo, self.cfg.scale.camera_height_m, self.cfg.frontend.warmup_keyframes,
                                      self.get_logger().info)

        def _write_trajectory(self, traj) -> list[str]:
            if len(traj.stamps_ns) == 0:
                return []
            return save_trajectory_files(traj, self.cfg.output.trajectory_dir)

        async def _srv_save(self, request, response):
            try:
                traj = await _worker_result(self.worker.call_soon(self._trajectory_to_write), SERVICE_TIMEOUT_S)
                files = self._write_trajectory(traj)
                response.success = bool(files)
                response.message = " ".join(files) if files else "no frames tracked yet"
            except (TimeoutError, RuntimeError, OSError) as exc:
                response.success, response.message = False, f"saving failed: {exc}"
            return response

        def _publish_diagnostics(self) -> None:
            import numpy as np

            w = self.worker
            health = self.gate.health(self._status, self.live and self.replay is None, w.last_accepted,
                                      w.last_refusal, w.refused_kinds)
            status = DiagnosticStatus(name=f"sginit_ros: {self.get_name()}", hardware_id="camera", message=health.message,
                                      level=getattr(DiagnosticStatus, health.level))
            lat = np.array(self._latency_ms) if self._latency_ms else None
            values = dict(self.gate.counts)
            values.update({f"worker_{k}": v for k, v in w.stats.items()})
            values.update({"queue_drops": w.stats["dropped"], "queued": w.queued, "keyframes": w.vo.keyframe_count,
                           "mapper_backlog": w.vo.mapper.backlog,  # (keyframes waiting for or in the optimisation)
                           "fps": round(w.processing_fps, 2),
                           "latency_ms_median": round(float(np.median(lat)), 1) if lat is not None else -1,
                           "latency_ms_p95": round(float(np.percentile(lat, 95)), 1) if lat is not None else -1,
                           "odometry_published": self.outputs.counts["odometry"]})
            status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
            arr = DiagnosticArray(status=[status])
            arr.header.stamp = self.get_clock().now().to_msg()
            self.diag_pub.publish(arr)

        # ---------------------------------------------------------------- shutdown
        def flush(self) -> list[str]:
            """Process what is queued, write the trajectory and close the output bag."""
            if self.replay is not None:
                self.replay.stop_event.set()
                self.replay.join(5.0)
            self.worker.stop(drain=True)
            files = []
            try:
                vo = self.worker.vo
                runs = vo.mapping_runs
                trajectory = self._trajectory_to_write(vo)  # (writes back what mapping still held)
                if (vo.background_mapping or vo.pipelined) and vo.mapping_runs != runs:
                    self.outputs.publish_map(vo)  # the last keyframes' Path and depth
                files = self._write_trajectory(trajectory)
                if files:
                    self.get_logger().info(f"trajectory written: {' '.join(files)}")
            finally:
                if self.view is not None:
                    self.view.close()
                if self.recorder is not None:
                    if self.replay is not None:
                        for t, raw in self.replay.source.raw_ground_truth():
                            self.recorder.write_raw(self.replay.source.gt_topic, "nav_msgs/msg/Odometry", raw, t)
                    self.recorder.close()
                    self.get_logger().info(f"outputs recorded to {self.recorder.path}: {self.recorder.counts}")
            return files

    return VoNode


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    user_args = argv[1:]
    ros_start = user_args.index("--ros-args") if "--ros-args" in user_args else len(user_args)
    if any(a in ("-h", "--help") for a in user_args[:ros_start]):
        print(usage())
        return 0
    if user_args[:ros_start]:
        print(f"vo_node: error: unrecognized arguments: {' '.join(user_args[:ros_start])} "
              "(parameters go after --ros-args; see --help)", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from sginit_ros.data.frame import DataError

    # Our own SIGINT/SIGTERM handling: stop spinning, then flush with the context still alive.
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = None
    code = 0
    try:
        node = _make_node_class()()
        # Single-threaded: every callback only converts and enqueues, and the services await
        # the worker as coroutines. rclpy's MultiThreadedExecutor re-submitted a callback
        # still queued in its thread pool on every spin: with the engine's threads holding
        # the GIL, thousands of copies piled up ahead of the images, which then arrived
        # ~0.6 s late in bursts that overflowed the live queue (the drops of long runs).
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and not stop.is_set() and not node.done.is_set():
            executor.spin_once(timeout_sec=0.1)
        if node.replay is not None and node.replay.error is not None:
            code = 1
    except (ConfigError, DataError) as exc:
        print(f"vo_node: error: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                node.flush()
            finally:
                node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
