"""The Dask worker plugin of `firerig process`: every worker of the cluster, also one that joins or is
restarted later, starts as a local worker does (pipeline.process._ready: imports, malloc settings)."""

from __future__ import annotations

from distributed.diagnostics.plugin import WorkerPlugin


class WorkerSetup(WorkerPlugin):
    name = "firerig-worker-setup"

    def setup(self, worker) -> None:
        from .process import _ready

        _ready()
