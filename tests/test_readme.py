"""The README's commands and snippets run as written (the examples cannot rot)."""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def blocks(lang):
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def test_the_main_job_and_its_python_snippet(tmp_path, monkeypatch):
    main_job = next(b for b in blocks("bash") if "tabletscreen simulate" in b).strip()
    cmd = main_job.split("&&")[-1].strip()
    args = shlex.split(cmd)
    assert args[0] == "tabletscreen"
    args = [str(ROOT / a) if a.startswith("campaigns/") else a for a in args]
    r = subprocess.run([sys.executable, "-m", "screening.cli", *args[1:]], cwd=tmp_path,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    monkeypatch.chdir(tmp_path)
    snippet = next(b for b in blocks("python") if "xr.open_dataset" in b)
    exec(compile(snippet, "README.md", "exec"), {"__name__": "readme"})  # noqa: S102


@pytest.mark.parametrize("block", [b for b in blocks("toml") if "die_diameter_mm" in b])
def test_the_press_file_example_parses(tmp_path, block):
    from screening.pressfile import read_press

    p = tmp_path / "press.toml"
    p.write_text(block)
    press = read_press(p, 1560.0, 0.3)
    assert press.die_diameter == pytest.approx(11.28e-3)
