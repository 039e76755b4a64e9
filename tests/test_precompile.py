"""pipeline.precompile: its small scene reaches every numba kernel a take's processing reaches, with the
same argument types, so that the caches it fills at set-up (scripts/setup.sh) leave nothing to compile."""

import numpy as np

from pipeline import precompile, process
from pipeline.reconstruct import run_task


def test_a_take_needs_no_kernel_signature_beyond_the_precompiled_ones(sim_take):
    take, cams = sim_take
    after_warm = precompile.warm()
    assert sum(after_warm.values()) >= 10  # it did reach the kernels (recon._kernels: rays, blobs, nnls, splats, fit, flow)
    assert {k.split(".")[2] for k, v in after_warm.items() if v} == {"blobs", "fit", "flow", "nnls", "rays", "splats"}
    spacetime = {"window": 2, "window_overlap": 0, "pose_rounds": 0, "select": False}  # poses: fit_frame's kernels
    for preset, options, n in (("spacetime", spacetime, 2), ("balanced", {}, 1), ("preview", {}, 1)):
        tasks, *_ = process.plan(take, cams, slice(0, n), preset, options)
        results = [r for t in tasks for r in run_task(t)]
        assert len(results) == n and all(np.isfinite(r["density"]).all() for r in results)
    assert precompile.compiled_signatures() == after_warm
