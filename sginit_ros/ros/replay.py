"""Offline mode (`replay_bag:=PATH`): frames come from a rosbag2 read in code
(rosbags; mcap or sqlite3) instead of subscriptions, with /clock from the bag.

replay_rate 0 processes every frame as fast as the engine goes (the worker
blocks the reader: deterministic, the same trajectory as `sginit run`);
replay_rate r > 0 paces the bag at r × real time and the worker behaves as
live (a full queue drops its oldest frame)."""
from __future__ import annotations

import threading
import time

from sginit_ros.data.frame import DataError
from sginit_ros.ros.worker import FrameItem


class BagReplay:
    def __init__(self, source, worker, rate: float, frame_id: str, publish_clock, log, stop_event: threading.Event):
        self.source = source
        self.worker = worker
        self.rate = rate
        self.frame_id = frame_id
        self.publish_clock = publish_clock
        self.log = log
        self.stop_event = stop_event
        self.submitted = 0
        self.error: Exception | None = None
        self.finished = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sginit_bag_replay", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def join(self, timeout=None) -> None:
        self._thread.join(timeout)

    def _run(self) -> None:
        wall0 = bag0 = None
        try:
            for frame in self.source:
                if self.stop_event.is_set():
                    break
                if self.rate > 0:
                    if wall0 is None:
                        wall0, bag0 = time.monotonic(), frame.stamp_ns
                    due = wall0 + (frame.stamp_ns - bag0) / 1e9 / self.rate
                    delay = due - time.monotonic()
                    if delay > 0 and self.stop_event.wait(delay):
                        break
                self.publish_clock(frame.stamp_ns)
                item = FrameItem(frame, self.frame_id, time.monotonic_ns())
                while not self.worker.submit(item, timeout=0.5):
                    if self.stop_event.is_set():
                        return
                self.submitted += 1
        except DataError as exc:
            self.error = exc
            self.log(f"replay stopped: {exc}")
        finally:
            self.finished.set()
