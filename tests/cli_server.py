"""Run many CLI invocations fast, each bounded by a timeout: one interpreter imports pipeline.cli once
(from the tree given as argv[1]), then forks a child per request (JSON lines on stdin: [argv, timeout]),
the child's stderr going to a file; replies one JSON line [exit status or null for a hang, stderr].
Used by tests.bad_inputs. No HDF5 file is open in the parent when it forks."""

import json
import os
import signal
import sys
import tempfile
import time

sys.path.insert(0, sys.argv[1])
os.chdir(sys.argv[1])
from pipeline.cli import main  # noqa: E402


def run(argv, timeout):
    with tempfile.TemporaryFile() as err:
        pid = os.fork()
        if pid == 0:
            os.setpgid(0, 0)  # its own process group: a hang is killed with every worker it started
            os.dup2(os.open(os.devnull, os.O_RDONLY), 0)  # requests are for the server alone
            os.dup2(err.fileno(), 2)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            rc = 1
            try:
                rc = main(argv)
            except SystemExit as e:
                rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
            except BaseException:
                import traceback

                traceback.print_exc()
                rc = 1
            sys.stderr.flush()
            os._exit(int(rc or 0))
        deadline = time.monotonic() + timeout
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                rc = os.waitstatus_to_exitcode(status)
                break
            if time.monotonic() > deadline:
                os.killpg(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                rc = None
                break
            time.sleep(0.02)
        err.seek(0)
        return rc, err.read().decode(errors="replace")


while line := sys.stdin.readline():
    argv, timeout = json.loads(line)
    print(json.dumps(run(argv, timeout)), flush=True)
