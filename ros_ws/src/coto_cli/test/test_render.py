"""`coto render`: an episode as a GIF whose episode is the one `coto evaluate` runs, and one-line refusals."""
import json

import pytest

from coto_cli.main import main

PIL = pytest.importorskip('PIL')


@pytest.fixture
def short_episodes(tmp_path):
    config = tmp_path / 'env.yaml'
    config.write_text('episode_steps: 20\n')
    return config


def test_a_rendered_episode_is_the_evaluated_one(tmp_path, short_episodes, capsys):
    gif = tmp_path / 'to.gif'
    assert main(['render', '--mode', 'to', '--episode', '2', '--every', '3', '--env-config', str(short_episodes),
                 '--out', str(gif)]) == 0
    rendered = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(['evaluate', '--mode', 'to', '--first-trial', '2', '--trials', '1', '--no-progress',
                 '--env-config', str(short_episodes), '--out', str(tmp_path / 'eval')]) == 0
    evaluated = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rendered['episode_return'] == evaluated['reward_mean']      # rendering does not change the episode
    assert rendered['seed'] == evaluated['first_seed'] == 1_000_000_002
    with PIL.Image.open(gif) as image:
        # Steps 0, 3, ..., 18 and the last one (19): 8 frames of camera + map + caption.
        assert image.n_frames == rendered['frames'] == 8
        assert image.size == (2 * (320 + 240), 2 * (240 + 36))      # --scale 2 by default
        assert image.info['duration'] == 150                        # 3 control steps of 0.05 s: real time


@pytest.mark.parametrize('extra, message', [
    (['--out', 'x.png'], 'must end in .gif'),
    (['--out', 'x.gif', '--every', '0'], '--every must be >= 1'),
    (['--out', 'x.gif', '--episode', '-1'], '--episode must be >= 0'),
    (['--out', 'x.gif', '--scale', '0'], '--scale must be 1 to 8'),
])
def test_bad_arguments_are_one_line(tmp_path, capsys, extra, message):
    extra = [str(tmp_path / e) if e.endswith(('.gif', '.png')) else e for e in extra]
    assert main(['render', '--mode', 'to', *extra]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith('coto render: ') and message in error and '\n' not in error


def test_a_policy_mode_needs_a_policy(tmp_path, capsys):
    assert main(['render', '--mode', 'coto', '--out', str(tmp_path / 'x.gif')]) == 2
    assert 'needs --policy' in capsys.readouterr().err
