"""The Dask side of `firerig process`: the worker plugin every worker gets (also one that joins or is
restarted later), and the quieter timers of the local clusters it starts.

A worker starts as a local worker does (pipeline.workers.ready: imports, malloc settings) and with Dask's
own timers slowed: its statistical profiler (every 10 ms) stopped, the event-loop health tick (20 ms), the
memory monitor (100 ms) and the system monitor (500 ms) at QUIET_MS. On 2 cores with 2 busy workers each
wake-up takes a core from a reconstruction: measured on 6 space-time windows of the realistic take (issue
22), 28,183 involuntary context switches and 74.7 CPU-seconds with Dask's defaults, 3,389 and 68.9 s with
these, and the parent (scheduler and client) 3.0 -> 0.5 CPU-seconds. Heartbeats, work stealing and the
memory limits stay; the profile is that of Dask's dashboard, which firerig does not use.
"""

from __future__ import annotations

from distributed.diagnostics.plugin import WorkerPlugin

QUIET_MS = {"tick": 1000, "memory_monitor": 1000, "monitor": 2000}  # worker periodic callbacks slowed to these
STOPPED = ("profile", "profile-cycle")  # and these stopped
QUIET_CONFIG = {  # the same for the scheduler and the nannies of a cluster that firerig starts (local-dask:N)
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.profile.enabled": False,
}


class WorkerSetup(WorkerPlugin):
    """pipeline.workers.ready on every worker, with the run's first task (None: imports and malloc only)."""

    name = "firerig-worker-setup"

    def __init__(self, first=None):
        self.first = first

    def setup(self, worker) -> None:
        from .workers import ready

        ready(self.first)
        callbacks = worker.periodic_callbacks
        for name in STOPPED:
            if name in callbacks:
                callbacks[name].stop()
        for name, ms in QUIET_MS.items():
            if name in callbacks:
                callbacks[name].callback_time = ms
