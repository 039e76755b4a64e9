"""`python -m tests.bad_inputs` (every malformed input the CLI must refuse in one line, exit 2, no traceback,
no input changed, no half-written output) as part of the suite: every case must keep the contract."""

import re
import subprocess
import sys

import pytest

from .conftest import ROOT


@pytest.mark.slow
@pytest.mark.timeout(1800)  # about 5 min on 2 loaded cores; a case that hangs counts as failed after 30 s
def test_every_bad_input_keeps_the_contract():
    done = subprocess.run(
        [sys.executable, "-m", "tests.bad_inputs"], cwd=ROOT, capture_output=True, text=True, timeout=1700
    )
    out = done.stdout
    failed = [line for line in out.splitlines() if line.startswith("FAIL")]
    m = re.search(r"^all\s+(\d+)/(\d+) keep the contract", out, re.M)
    assert m, out[-3000:] + done.stderr[-3000:]
    assert not failed and done.returncode == 0, "\n".join(failed) or done.stderr[-3000:]
    assert m.group(1) == m.group(2) and int(m.group(2)) >= 100  # the cases ran (~120)
