"""`coto compare`: paired differences of two evaluations, checked against a hand computation, and its refusals."""
import json
import math

import pytest

from coto_cli.compare import compare, read_returns
from coto_cli.main import main


def _write(directory, rows, header='episode,seed,episode_return'):
    directory.mkdir(parents=True, exist_ok=True)
    lines = [header] + [f'{i},{seed},{value}' for i, (seed, value) in enumerate(rows)]
    (directory / 'episodes.csv').write_text('\n'.join(lines) + '\n')
    return directory


def test_the_paired_difference_is_the_mean_of_per_episode_differences_with_its_t_interval(tmp_path):
    a = _write(tmp_path / 'a', [(10, 3.0), (11, 5.0), (12, 4.0)])
    b = _write(tmp_path / 'b', [(12, 2.9), (10, 2.0), (11, 3.8)])   # order does not matter: seeds pair them
    result = compare(read_returns(a), read_returns(b))
    differences = [1.0, 1.2, 1.1]
    mean = sum(differences) / 3
    std = math.sqrt(sum((d - mean) ** 2 for d in differences) / 2)
    assert result['difference_mean'] == pytest.approx(mean)
    assert result['difference_ci95'] == pytest.approx(4.302652729749464 * std / math.sqrt(3), rel=1e-9)
    assert result['first_wins'] == 3 and result['second_wins'] == 0
    assert result['excludes_zero'] is True
    assert result['seeds'] == '10..12'


def test_the_command_prints_the_verdict_and_one_json_line(tmp_path, capsys):
    a = _write(tmp_path / 'a', [(1, 1.0), (2, 2.0), (3, 3.0), (4, 4.0)])
    b = _write(tmp_path / 'b', [(1, 1.5), (2, 1.5), (3, 3.5), (4, 3.5)])
    assert main(['compare', str(a), str(b / 'episodes.csv')]) == 0
    out = capsys.readouterr().out.splitlines()
    assert 'includes 0' in out[3]
    summary = json.loads(out[-1])
    assert summary['episodes'] == 4 and summary['difference_mean'] == pytest.approx(0.0)
    assert main(['compare', str(a), str(b), '--episodes', '2']) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])['seeds'] == '1..2'


@pytest.mark.parametrize('case, message', [
    ('different', 'different episodes'),
    ('missing', 'no episodes.csv'),
    ('column', "no column 'episode_return'"),
    ('nan', 'is not a number'),
    ('too-few', 'at least 2 episodes'),
])
def test_what_cannot_be_compared_is_refused_in_one_line(tmp_path, capsys, case, message):
    a = _write(tmp_path / 'a', [(1, 1.0), (2, 2.0), (3, 3.0)])
    b = _write(tmp_path / 'b', [(1, 1.0), (2, 2.0), (4, 3.0)])
    argv = ['compare', str(a), str(b)]
    if case == 'missing':
        argv[2] = str(tmp_path / 'nowhere')
    elif case == 'column':
        _write(tmp_path / 'b', [(1, 1.0)], header='episode,seed,reward')
    elif case == 'nan':
        (b / 'episodes.csv').write_text('episode,seed,episode_return\n0,1,oops\n')
    elif case == 'too-few':
        argv += ['--episodes', '1']
    assert main(argv) == 2
    error = capsys.readouterr().err
    assert message in error and error.count('\n') == 1
    if case == 'different':       # ... and the same command with --common compares the shared seeds
        assert main(argv + ['--common']) == 0
        assert json.loads(capsys.readouterr().out.splitlines()[-1])['episodes'] == 2
