"""The package rules of ARCHITECTURE.md: cores are ROS-free, imports go one way."""

import pkgutil
import subprocess
import sys

import pytest

import afm_controllers
import afm_stage_sim

CORE_MODULES = sorted(
    f'afm_stage_sim.{m.name}' for m in pkgutil.iter_modules(afm_stage_sim.__path__)
    if m.name not in ('nodes',))


@pytest.mark.parametrize('module', CORE_MODULES + ['afm_stage_sim.cli.hem'])
def test_core_modules_do_not_import_ros(module):
    code = (f'import sys, {module}; '
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'afm_controllers')); print(','.join(bad))")
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == '', f'{module} imports {proc.stdout.strip()}'


@pytest.mark.parametrize('module', sorted(
    f'afm_controllers.{m.name}' for m in pkgutil.iter_modules(afm_controllers.__path__)))
def test_controller_cores_do_not_import_ros(module):
    code = (f'import sys, {module}; '
            "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy')))")
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == '', proc.stdout + proc.stderr


def test_afm_msgs_py_does_not_import_the_other_packages():
    code = ('import sys, afm_msgs_py.topics, afm_msgs_py.convert; '
            "print(','.join(m for m in sys.modules if m.split('.')[0] in "
            "('afm_stage_sim', 'afm_controllers')))")
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == '', proc.stdout + proc.stderr
