"""Benchmarks, each against a peer in the same run, reporting ratios: `firerig bench NAME` (bench.command,
registered through the firerig.commands entry point).

    recon      reconstruction quality and speed on simulated flames (bench.recon; scenes in bench.scenes)
    independent  the same methods on scenes without the inverse crime: a 2x finer truth imaged by an
               independent supersampled ray march (bench.independent)
    real       ScalarFlow's real smoke, train02 held out (bench.real; skips without the data)
    scale      seconds per timestep and peak memory against image size, sim rig and ScalarFlow (bench.scale)
    render     image-based rendering (thesis Table 5.3): ray tracing, LDI and MLVR held-out errors (bench.render)
    calibration  `calibrate --images` against OpenCV's stereoCalibrate on OpenCV's real chessboards
    capture    recorder throughput against a bare Aravis loop on simulated GigE cameras (bench.capture)
    pipeline   batch-processing throughput on 1 and 2 local workers and Dask (bench.pipeline)
    reference  deterministic errors of a fixed set of reconstructions, to compare across a refactor

Each module has `add_arguments(parser)` and `run(args) -> int`; bench.harness is the shared CSV, log and
BLAS-thread code; bench.plots draws from the rows alone.
"""

TARGETS = ("recon", "independent", "real", "scale", "render", "calibration", "capture", "pipeline", "reference")

__all__ = ["TARGETS"]
