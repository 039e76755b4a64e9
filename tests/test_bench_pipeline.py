"""bench.profiling's measurement of one task, and `bench pipeline --profile`'s refusal without a realistic take."""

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
