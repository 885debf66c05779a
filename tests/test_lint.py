"""The repository passes its linter (ruff.toml): `make test` fails on an unused import, an undefined name, a
late-bound loop variable in a callback, ... The rules and why: ruff.toml."""
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def ruff() -> str:
    found = Path(sys.executable).with_name('ruff')
    return str(found) if found.exists() else (shutil.which('ruff') or 'ruff')


def test_the_tree_is_lint_clean():
    result = subprocess.run([ruff(), 'check', '--no-cache', '--output-format', 'concise', str(REPO)],
                            cwd=REPO, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr


def test_the_linter_finds_what_it_is_configured_for(tmp_path):
    """Not a linter that passes everything: it reads ruff.toml and reports a planted unused import."""
    planted = tmp_path / 'planted.py'
    planted.write_text('import os\n')
    result = subprocess.run([ruff(), 'check', '--no-cache', '--config', str(REPO / 'ruff.toml'), str(planted)],
                            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 1 and 'F401' in result.stdout, result.stdout + result.stderr
