"""The Dask worker plugin of `firerig process`: every worker of the cluster, also one that joins or is
restarted later, starts as a local worker does (pipeline.workers.ready: imports, malloc settings), and
without the worker's statistical profiler.

Dask's profiler wakes the worker's event loop every 10 ms (distributed.worker.profile.interval) to walk the
stacks of the task threads; with the GIL handed to it and back ~150 times a second (with the event-loop tick
every 20 ms), a reconstruction task ran 15-25 % longer in a Dask worker than in a local one (issue 22:
3,500 voluntary context switches in a 10 s task against 30). Its figures are those of Dask's dashboard
'Profile' page, which firerig does not use; the heartbeats, the memory monitor and work stealing stay.
"""

from __future__ import annotations

from distributed.diagnostics.plugin import WorkerPlugin

QUIET = ("profile", "profile-cycle")  # the worker's periodic callbacks stopped


class WorkerSetup(WorkerPlugin):
    name = "firerig-worker-setup"

    def setup(self, worker) -> None:
        from .workers import ready

        ready()
        for name in QUIET:
            callback = worker.periodic_callbacks.get(name)
            if callback is not None:
                callback.stop()
