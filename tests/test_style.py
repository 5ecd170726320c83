"""The house's habits, checked with the tests: ruff's lint and format are clean (settings in
pyproject.toml), so a change that breaks them fails here, not in review."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def ruff(*args):
    exe = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    if not Path(exe).exists():
        pytest.skip("ruff is not installed (pip install -e '.[test]' brings it)")
    return subprocess.run([exe, *args], cwd=ROOT, capture_output=True, text=True)


def test_ruff_lint_is_clean():
    out = ruff("check", ".")
    assert out.returncode == 0, out.stdout + out.stderr


def test_ruff_format_is_clean():
    out = ruff("format", "--check", ".")
    assert out.returncode == 0, "run `ruff format .`:\n" + out.stdout + out.stderr


# The project speaks of itself in versions and dates: development history lives in git.
_HISTORY = re.compile(r"\b" + "ses" + r"sions?\b|\bissues? #?\d+|\bissue-\d+", re.IGNORECASE)
_TEXT = {".py", ".md", ".yaml", ".yml", ".toml", ".txt", ".json", ".cfg", ".ini", ""}


def _project_files() -> list[Path]:
    try:
        out = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
        files = [ROOT / name for name in out]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: every file but the venvs
        files = [p for p in ROOT.rglob("*") if p.is_file() and not any(part.startswith(".venv") for part in p.parts)]
    return [p for p in files if p.exists()]


def test_no_development_history_in_names_or_text():
    hits = []
    for path in _project_files():
        rel = path.relative_to(ROOT).as_posix()
        if _HISTORY.search(rel.replace("_", " ").replace("/", " ")):
            hits.append(f"{rel}: file name")
        if path.suffix not in _TEXT or path.stat().st_size > 2_000_000:
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        for number, line in enumerate(text.splitlines(), 1):
            if _HISTORY.search(line):
                hits.append(f"{rel}:{number}: {line.strip()[:100]}")
    assert not hits, "say versions and dates, not development history:\n" + "\n".join(hits[:40])
