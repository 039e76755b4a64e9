"""Test-only wrapper: `python -m tests.kill_after N firerig-args...` runs the CLI and SIGKILLs the process
once N timesteps are stored (exactly N with one worker), by patching DensityWriter.commit from outside the
product code (the kill hook used to live in pipeline.process)."""

import os
import signal
import sys

from pipeline import density
from pipeline.cli import main  # first: pins BLAS before numpy loads


def patch(n: int) -> None:
    commit = density.DensityWriter.commit
    stored = [0]

    def killing_commit(self, *a, **k):
        out = commit(self, *a, **k)
        stored[0] += len(out)
        if stored[0] >= n:
            os.kill(os.getpid(), signal.SIGKILL)
        return out

    # the point of this wrapper: patch the class from outside the product code
    density.DensityWriter.commit = killing_commit  # type: ignore[method-assign]


if __name__ == "__main__":
    patch(int(sys.argv[1]))
    sys.exit(main(sys.argv[2:]))
