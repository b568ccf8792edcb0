"""Tracking beside a mapper thread, as vo_node's worker does it, for the background-mapping tests."""
import threading
import time


def track_with_mapper_thread(vo, frames, after_track=None):
    """Track `frames` while a second thread loops vo.map_pending() (a run that raises RuntimeError ends
    the loop); after_track(vo) runs after each frame. Returns the results and the mapper's errors."""
    stop, errors = threading.Event(), []

    def mapper():
        while not stop.is_set():
            try:
                if not vo.map_pending():
                    time.sleep(0.002)
            except RuntimeError as exc:
                errors.append(exc)
                return

    thread = threading.Thread(target=mapper)
    thread.start()
    results = []
    try:
        for f in frames:
            results.append(vo.track(f))
            if after_track is not None:
                after_track(vo)
    finally:
        stop.set()
        thread.join()
    return results, errors
