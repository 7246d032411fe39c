"""The package's import layers (pyproject [tool.importlinter]) hold."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_imports_point_one_way():
    lint = Path(sys.executable).with_name("lint-imports")
    out = subprocess.run([str(lint)], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout


def test_kalman_is_pure_linear_algebra():
    src = (ROOT / "mcstudy" / "estimation" / "kalman.py").read_text()
    assert "from ." not in src and "import mcstudy" not in src
