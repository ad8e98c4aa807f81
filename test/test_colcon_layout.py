"""colcon builds the package and installs executables where `ros2 run` looks."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
COLCON = Path(sys.executable).with_name('colcon')


def tracked_files():
    """List the files a clean clone has (git ls-files), so the build sees no local clutter."""
    out = subprocess.run(['git', 'ls-files'], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.split()
    return [f for f in out if not f.startswith(('test/', 'bags/', '.ci/', 'docs/'))]


@pytest.mark.ros
@pytest.mark.slow
def test_colcon_build_installs_console_scripts_in_lib_package(tmp_path):
    if not COLCON.exists():
        pytest.fail(f'colcon is not installed next to {sys.executable}; run make venv')
    src = tmp_path / 'ws' / 'src' / 'afm_stage'
    for rel in tracked_files():
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, src / rel)
    ws = tmp_path / 'ws'
    proc = subprocess.run([str(COLCON), 'build', '--event-handlers', 'console_direct-'],
                          cwd=ws, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    install = ws / 'install' / 'afm_stage'
    for name in ('afm-hem', 'stage_sim', 'field_source', 'afm-stage-bench',
                 'afm-open-loop-demo', 'controller', 'inverse_filter', 'reference', 'afm-sim',
                 'afm-fidelity', 'afm-closed-loop', 'afm-loop-bench'):
        exe = install / 'lib' / 'afm_stage' / name
        assert exe.is_file() and os.access(exe, os.X_OK), name
    script = install / 'lib' / 'afm_stage' / 'afm-hem'
    assert (install / 'share' / 'afm_stage' / 'package.xml').is_file()
    assert (install / 'share' / 'afm_stage' / 'config' / 'pzt5h_lognormal.yaml').is_file()
    assert (install / 'share' / 'afm_stage' / 'config' / 'stage.yaml').is_file()
    assert (install / 'share' / 'ament_index' / 'resource_index' / 'packages' /
            'afm_stage').is_file()
    site = next((install / 'lib').glob('python3*/site-packages'))
    env = dict(os.environ, PYTHONPATH=str(site))
    proc = subprocess.run([str(script), '--help'], capture_output=True, text=True, env=env,
                          timeout=60)
    assert proc.returncode == 0 and 'afm-hem' in proc.stdout
    # The install warmed numba's cache beside the installed sources: the first process
    # after the build loads every kernel and compiles none (no 12 s first start).
    from test_ros_user import kernel_cache_probe
    code, called = kernel_cache_probe()
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env=env, cwd=tmp_path, timeout=300, check=True).stdout.split()
    assert int(out[0]) == 0 and int(out[1]) >= len(called) and out[2] == '-', out
    assert list((site / 'afm_stage_sim' / 'hysteresis' / '__pycache__').glob('*.nbi'))
