"""The repository speaks of the product, not of its own history.

What the product is and does, and the command that reproduces each figure, belong in the README, the docs, the
results, the code and its comments; what changed and when belongs in git and `CHANGELOG.md`. So no tracked file
is named after a development session, and no product text numbers the sessions or the issues it came from.
Results made by older code live in `results/archive/`, named by what they hold, with the commit that made them.
"""
import re
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: Where the product speaks (CHANGELOG.md, the one place for history, is not among them).
PRODUCT_PATHS = ('README.md', 'CONTRIBUTING.md', 'docs', 'results', 'studies', 'docker', 'ros_ws', 'bench',
                 'scripts', 'tests')
#: Assembled from parts so that this file does not match its own patterns.
HISTORY_TALK = '|'.join(('sess' + r'ion [0-9]+', 'iss' + r'ue #[0-9]+'))
SESSION_IN_A_NAME = re.compile('sess' + r'ion[-_ ]?[0-9]', re.IGNORECASE)


def _git(*args: str) -> subprocess.CompletedProcess:
    if shutil.which('git') is None or not (REPO / '.git').exists():
        pytest.skip('not a git checkout (e.g. a source tarball): nothing to list tracked files with')
    return subprocess.run(['git', '-C', str(REPO), *args], capture_output=True, text=True, timeout=60)


def test_no_tracked_file_is_named_after_a_session():
    listed = _git('ls-files', '-z')
    assert listed.returncode == 0, listed.stderr
    named = [path for path in listed.stdout.split('\0') if SESSION_IN_A_NAME.search(path)]
    assert not named, ('files named after a development session; name them by what they hold (results made by '
                       'older code go to results/archive/ with the commit that made them):\n' + '\n'.join(named))


def test_no_product_text_speaks_of_sessions_or_issue_numbers():
    # -I: binary files (checkpoints, figures) are not text; -i -E: the patterns as written, any case.
    found = _git('grep', '-I', '-n', '-i', '-E', HISTORY_TALK, '--', *PRODUCT_PATHS)
    assert found.returncode in (0, 1), found.stderr        # 1: nothing found
    lines = found.stdout.splitlines()
    files = sorted({line.split(':', 1)[0] for line in lines})
    assert not lines, (f'{len(lines)} lines in {len(files)} files speak of the project\'s history ('
                       f'{HISTORY_TALK}); say what the product does now and which command reproduces a figure, '
                       f'and put what changed when in CHANGELOG.md:\n  files: {", ".join(files)}\n'
                       + '\n'.join(f'  {line[:200]}' for line in lines))
