"""Run a command and measure its own peak memory, not the test process's.

Why a launcher: a child forked from the test process starts with the test process's
resident pages counted, and ``exec`` keeps that high-water mark in ``ru_maxrss``; a pytest
worker that had grown past a limit (a describing table computed in-process) made every
child it started look as large. The launcher is a fresh, small Python; the command it
forks and waits for is measured alone.
"""

import os
import subprocess
import sys
import time

_LAUNCHER = r'''
import os, resource, sys
report, limit, argv = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
pid = os.fork()
if pid == 0:
    if limit:
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    os.execvp(argv[0], argv)
_, status, usage = os.wait4(pid, 0)
with open(report, 'w') as fh:
    fh.write(str(usage.ru_maxrss))
sys.exit(os.waitstatus_to_exitcode(status))
'''


def run_measured(cmd, cwd, *, address_space_kb=0):
    """Run ``cmd`` in ``cwd``; return (exit status, stderr, wall s, its peak RSS in MB).

    ``address_space_kb``: an address-space limit for the command (``ulimit -v``), 0 for none.
    """
    report = os.path.join(str(cwd), '.peak_rss_kb')
    start = time.monotonic()
    proc = subprocess.run([sys.executable, '-c', _LAUNCHER, report,
                           str(address_space_kb * 1024), *cmd], stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, cwd=cwd)
    wall = time.monotonic() - start
    with open(report, encoding='ascii') as fh:
        peak_kb = int(fh.read())
    os.unlink(report)
    return proc.returncode, proc.stderr.decode(), wall, peak_kb / 1024
