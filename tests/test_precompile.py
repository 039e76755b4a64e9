"""pipeline.precompile: its small scene reaches every numba kernel a take's processing reaches, with the
same argument types, so that the caches it fills at set-up (scripts/setup.sh) leave nothing to compile."""

import pathlib
import subprocess
import sys

import numpy as np

from pipeline import precompile, process
from pipeline.reconstruct import run_task


def test_a_take_needs_no_kernel_signature_beyond_the_precompiled_ones(sim_take):
    take, cams = sim_take
    after_warm = precompile.warm()
    assert sum(after_warm.values()) >= 10  # it did reach the kernels (recon._kernels)
    assert {k.split(".")[2] for k, v in after_warm.items() if v} == {
        "blobs",
        "fit",
        "flow",
        "grid",
        "nnls",
        "rays",
        "splats",
    }
    spacetime = {"window": 2, "window_overlap": 0, "pose_rounds": 0, "select": False}  # poses: fit_frame's kernels
    for preset, options, n in (("spacetime", spacetime, 2), ("balanced", {}, 1), ("preview", {}, 1)):
        tasks, *_ = process.plan(take, cams, slice(0, n), preset, options)
        results = [r for t in tasks for r in run_task(t)]
        assert len(results) == n and all(np.isfinite(r["density"]).all() for r in results)
    assert precompile.compiled_signatures() == after_warm


def test_worker_start_up_loads_numba_from_the_cache():
    """pipeline.workers.ready starts numba (its first kernel call, ~0.24 s) in a fresh process before any task,
    and finds the fit's kernel in the cache that set-up filled: loaded, not compiled."""
    code = (
        "from pipeline import workers; from recon._kernels import fit; workers.ready(None); "
        "print(len(fit.ray_depths.signatures), sum(fit.ray_depths.stats.cache_hits.values()))"
    )
    root = pathlib.Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root)
    assert out.stdout.split() == ["1", "1"]
