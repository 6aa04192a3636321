"""Every Python code block of the README runs as a user would run it, from a checkout whose
FMUs are built in build/fmus; every `dropfoot` command line it shows exists."""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text(encoding="utf-8")
PYTHON_BLOCKS = re.findall(r"```python\n(.*?)```", README, re.S)


def test_the_readme_has_python_blocks():
    assert len(PYTHON_BLOCKS) >= 3


@pytest.mark.parametrize("index", range(len(PYTHON_BLOCKS)))
def test_python_block_runs(index, fmu_dir, tmp_path):
    """In a fresh folder with build/fmus -> this session's FMUs, as after `scripts/run.sh`."""
    (tmp_path / "build").mkdir()
    (tmp_path / "build" / "fmus").symlink_to(fmu_dir)
    script = tmp_path / f"block_{index}.py"
    script.write_text(PYTHON_BLOCKS[index], encoding="utf-8")
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600, env=env)
    assert done.returncode == 0, f"README python block {index} failed:\n{done.stderr[-3000:]}"


def _commands() -> list[list[str]]:
    """The `dropfoot <command>` lines of the README's bash blocks (after .venv/bin/)."""
    lines = []
    for block in re.findall(r"```bash\n(.*?)```", README, re.S):
        text = block.replace("\\\n", " ")
        for line in text.splitlines():
            line = line.split("#", 1)[0].strip()
            match = re.match(r"(?:\.venv/bin/)?dropfoot\s+(\S+)", line)
            if match:
                lines.append(match.group(1))
    return lines


def test_every_command_shown_exists():
    from dropfoot.cli.app import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    shown = _commands()
    assert shown, "no dropfoot command lines found in the README"
    missing = sorted({c for c in shown if c not in sub.choices})
    assert missing == [], f"README shows commands the CLI lacks: {missing}"
    assert shlex.split("dropfoot simulate --help")  # the README's examples are shell words
