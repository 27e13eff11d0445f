"""The scene's command without its extra: one line, exit status 2 (runs whether or not MuJoCo is
installed: the import is blocked in a subprocess)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("blocked", ["mujoco", "imageio"])
def test_scene_without_the_extra_says_so_in_one_line(tmp_path, blocked):
    code = (f"import sys; sys.modules[{blocked!r}] = None\n"
            "from engagerl.cli import main\n"
            f"sys.exit(main(['scene', '--out', {str(tmp_path / 'o')!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                       timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1, r.stderr
    assert "engagerl[scene]" in r.stderr and blocked in r.stderr
    assert not (tmp_path / "o").exists()


def test_help_lists_scene_without_importing_mujoco():
    code = ("import sys; sys.modules['mujoco'] = None\n"
            "from engagerl.cli import build_parser\n"
            "print(build_parser().format_help())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "scene" in r.stdout
