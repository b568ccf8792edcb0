"""Pipelined mapping's one job in flight (frontend.mapping_schedule): keyframe k's window
optimisation starts on the process's mapper thread when k is made and is handed back when
keyframe k+1 is made. The job is a snapshot taken under the map's lock (Mapper.plan) and the
map is written only when it is handed back, so what the tracker reads between two keyframes
is fixed whatever the two threads' timing: a batch run and a live one give the same poses."""
from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from functools import lru_cache


class PipelinedMapping:
    def __init__(self):
        self._job = None
        self._future: Future | None = None

    @property
    def busy(self) -> bool:
        return self._future is not None

    def start(self, mapper, K_ba) -> None:
        """Under the map's lock: plan what is queued and optimise it on the mapper thread."""
        assert self._future is None, "a job is still in flight"
        job = mapper.plan(K_ba)
        if job is not None:
            self._job, self._future = job, _mapper_thread().submit(mapper.optimize, job)

    def collect(self):
        """(job, result) of the job in flight, waiting for it (its error is raised here), or None."""
        if self._future is None:
            return None
        job, future = self._job, self._future
        self._job = self._future = None
        return job, future.result()

    def discard(self) -> None:
        """Wait for the job in flight and drop it (a reset: it must not write into the next map)."""
        if self._future is not None:
            future = self._future
            self._job = self._future = None
            future.exception()  # (waits; an error of a dropped job is moot)


@lru_cache(maxsize=None)
def _mapper_thread() -> ThreadPoolExecutor:
    """One mapper thread for the process (odometries come and go with resets)."""
    return ThreadPoolExecutor(1, thread_name_prefix="mapper")
