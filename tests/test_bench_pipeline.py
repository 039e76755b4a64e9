"""bench.profiling's measurement of one task, `bench pipeline --profile`'s refusal without a realistic take, and
bench.ceiling's paired kernels."""

from bench.profiling import task_usage
from pipeline import process
from pipeline.cli import main
from tests.test_pipeline import one_line_error


def test_task_usage_counts_the_tasks_own_thread(sim_take):
    take, cams = sim_take
    options = {"window": 2, "window_overlap": 0, "pose_rounds": 0, "select": False}
    tasks, *_ = process.plan(take, cams, slice(0, 2), "spacetime", options)
    u = task_usage(tasks[0])
    assert set(u) == {"wall_s", "cpu_s", "minor_faults", "voluntary_switches", "involuntary_switches"}
    assert 0 < u["cpu_s"] <= 1.05 * u["wall_s"] + 0.05  # one thread: no more CPU than wall time
    assert min(u.values()) >= 0


def test_profile_needs_the_realistic_take(tmp_path, capsys):
    assert main(["bench", "pipeline", "--profile", "--realistic", "0", "--timesteps", "0", "--out", str(tmp_path)]) == 2
    one_line_error(capsys, "--profile profiles the realistic take")


def test_ceiling_runs_the_pair_at_once_and_gives_a_speedup_per_kernel():
    """bench.ceiling: the two processes of a pair really overlap in time, and every kernel gets a speedup."""
    from bench import ceiling

    (s0, e0), (s1, e1) = ceiling.timed(0, 2, scale=0.05)
    assert max(s0, s1) < min(e0, e1)  # both were running at once
    speedups = ceiling.measure(scale=0.02)
    assert set(speedups) == set(ceiling.KERNELS)
    assert all(0.3 < v < 3.0 for v in speedups.values())  # 2 processes: neither stalled nor impossibly fast
