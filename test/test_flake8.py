"""Lint the code the way ament_flake8 does (max-line-length 99, see setup.cfg)."""

from pathlib import Path
import subprocess
import sys

REPO = Path(__file__).resolve().parents[1]
TARGETS = ['parallel_platform', 'hinf_accel', 'platform_graph', 'launch', 'tools', 'test', 'bench',
           'setup.py']


def test_flake8():
    targets = [t for t in TARGETS if (REPO / t).exists()]
    # cwd=REPO so flake8 picks up the [flake8] section of setup.cfg.
    proc = subprocess.run(
        [sys.executable, '-m', 'flake8', '--max-line-length=99', *targets],
        cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, (
        f'flake8 found {len(proc.stdout.splitlines())} problem(s):\n'
        f'{proc.stdout}{proc.stderr}')
