"""Shared fixtures: small and thesis-sized models, random reversal-rich inputs."""

import atexit
import os
import shutil
import tempfile

import numpy as np
import pytest

from afm_stage_sim.hysteresis.model import HysteresisModel

# One private DDS domain per test run, localhost only (other ROS graphs may be
# running on this machine); child processes and in-process nodes created in the
# tests inherit it (rmw reads it at init, after this import).
# Under pytest-xdist worker i of n takes a domain = i (mod n): workers of one run never meet.
_WORKERS = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1'))
_WORKER = int(os.environ.get('PYTEST_XDIST_WORKER', 'gw0')[2:])
os.environ['ROS_DOMAIN_ID'] = str(10 + os.getpid() % max(1, 80 // _WORKERS) * _WORKERS + _WORKER)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# The controllers' design cache of this run (its nodes share it), not the user's.
if 'AFM_STAGE_CACHE' not in os.environ:
    os.environ['AFM_STAGE_CACHE'] = tempfile.mkdtemp(prefix='afm-test-cache-')
    atexit.register(shutil.rmtree, os.environ['AFM_STAGE_CACHE'], True)

PZT5H = dict(eta=1.03e7, Ec_bar=7.58e5, c=0.239, b=2.98e10, C=1.42e-12)


def lognormal(n=24, **kw):
    """Build the thesis's PZT5H lognormal/normal fit on an n x n grid."""
    return HysteresisModel.lognormal_normal(N_i=n, N_j=n, **PZT5H, **kw)


def general(n=24, seed=0):
    """General densities with random, symmetric nu_2."""
    rng = np.random.default_rng(seed)
    nu_1 = rng.uniform(0.0, 1.0, n) * 1e-6
    half = rng.uniform(0.0, 1.0, n // 2) * 1e-6
    nu_2 = np.concatenate([half, half[::-1]])
    return HysteresisModel.general(eta=9e6, nu_1=nu_1, nu_2=nu_2, N_i=n, N_j=n)


def joint(n=24, seed=1):
    """Build a random nonnegative joint density (asymmetric on purpose)."""
    rng = np.random.default_rng(seed)
    return HysteresisModel.joint(eta=1.1e7, nu=rng.uniform(0, 1, (n, n)) * 1e-12 * 3, N_i=n,
                                 N_j=n)


def reversal_rich_field(n=3000, seed=0, scale=4e6):
    """Piecewise-linear random field with a reversal every few samples (V/m)."""
    rng = np.random.default_rng(seed)
    turns = rng.uniform(-scale, scale, n // 6 + 2)
    lengths = rng.integers(1, 12, turns.size - 1)
    pieces = [np.linspace(a, b, k, endpoint=False) for a, b, k in zip(turns[:-1], turns[1:],
                                                                      lengths)]
    return np.concatenate(pieces)[:n]


@pytest.fixture(params=['lognormal_normal', 'general', 'joint'])
def any_model(request):
    """One model of each density family."""
    return {'lognormal_normal': lognormal, 'general': general, 'joint': joint}[request.param]()


@pytest.fixture
def procs(tmp_path_factory):
    """Track the ROS processes a test starts; stop them (by PID) at the end.

    They run in a working directory of their own, as a user's nodes do, so a path
    the source tree alone makes valid is caught.
    """
    from rosgraph import Processes
    p = Processes(tmp_path_factory.mktemp('cwd'))
    yield p
    p.stop_all()


def pytest_collection_modifyitems(items):
    """Mark every test that starts ROS processes ``ros``, whether or not it says so.

    ``make test`` runs the tests without the mark in parallel and the ``ros`` ones alone
    after them, so a test that starts nodes must never be missed by the mark.
    """
    for item in items:
        if 'procs' in getattr(item, 'fixturenames', ()):
            item.add_marker(pytest.mark.ros)
