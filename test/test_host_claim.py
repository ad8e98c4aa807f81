"""A name one process on this host holds: refused to a second at once, freed by any end."""

import signal
import subprocess
import sys

import pytest

from afm_msgs_py.errors import ClaimedError
from afm_msgs_py.host_claim import claim, claim_directory

HOLDER = ('import sys, time\n'
          'from afm_msgs_py.host_claim import claim\n'
          'held = claim(int(sys.argv[1]), [sys.argv[2]])\n'
          'print("held", flush=True)\n'
          'time.sleep(600)\n')


@pytest.fixture
def holder():
    """Start a process that claims ``/t/stage_sim`` in domain 230; kill it at the end."""
    started = []

    def start(name='/t/stage_sim', domain=230):
        proc = subprocess.Popen([sys.executable, '-c', HOLDER, str(domain), name],
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == 'held'
        started.append(proc)
        return proc
    yield start
    for proc in started:
        proc.kill()
        proc.wait()


def test_a_held_name_is_refused_naming_the_holder_and_other_domains_are_free(holder):
    first = holder()
    with pytest.raises(ClaimedError, match=rf'/t/stage_sim is held by PID {first.pid}'):
        claim(230, ['/t/other', '/t/stage_sim'])
    # The name claimed before the refused one was given up again.
    claim(230, ['/t/other']).release()
    claim(229, ['/t/stage_sim']).release()         # another domain: another graph


@pytest.mark.parametrize('end', [signal.SIGKILL, signal.SIGTERM])
def test_a_holder_that_dies_however_it_dies_frees_its_name(holder, end):
    first = holder()
    first.send_signal(end)
    first.wait()
    claim(230, ['/t/stage_sim']).release()


def test_a_released_claim_leaves_no_file_behind():
    before = set(claim_directory().iterdir())
    claim(230, ['/t/clean']).release()
    assert set(claim_directory().iterdir()) == before
