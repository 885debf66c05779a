"""The study file of `coto study`: typed resolution, and one-line errors (exit 2) for every kind of mistake."""
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from coto_cli.main import main
from coto_cli.study_spec import StudyError, closest_key, load_study, parse_study

REPO = Path(__file__).resolve().parents[4]
BASE = {'name': 't', 'steps': 1000, 'seeds': [0], 'variants': {'a': {}}}


def study(**changes):
    return parse_study({**BASE, **changes}, Path('t.yaml'))


def error_of(**changes) -> str:
    with pytest.raises(StudyError) as info:
        study(**changes)
    message = str(info.value)
    assert '\n' not in message
    return message


def test_the_leads_screen_study_is_valid_and_resolves_like_its_launch_script():
    screen = load_study(REPO / 'studies' / 'screen.yaml')
    assert (screen.steps, screen.budget, screen.snapshot_every, screen.seeds) == (300000, 150000, 50000, (0, 1))
    assert screen.evaluation.trials == 30 and screen.evaluation.deterministic == (True, False)
    cf = screen.variants['pinned-cf']
    assert cf.algo == 'coto-ppo' and cf.planner_preset == 'progress-pinned'
    assert cf.ppo['minibatch_size'] == 64 and cf.ppo['total_steps'] == 300000 and cf.ppo['advantage_centering'] is False
    # `coto train --planner-preset progress-pinned` trains with the preset and no wall-clock deadline.
    assert cf.planner['velocity_command_stage'] == 2 and cf.planner['time_budget_s'] == 10.0
    assert screen.variants['paper-cfbc'].planner['stage_distance_weight'] == 0.0
    assert [str(p) for p in screen.references.ppo_runs] == ['results/seeds/ppo-s1', 'results/seeds/ppo-s2']


def test_every_study_in_the_repository_is_valid():
    files = sorted((REPO / 'studies').glob('*.yaml'))
    assert files
    for file in files:
        load_study(file)


def test_defaults():
    s = study()
    assert s.budget == 1000 and s.snapshot_every == 0 and s.out == Path('runs/t')
    assert s.variants['a'].algo == 'coto-ppo' and s.variants['a'].planner['time_budget_s'] == 10.0
    assert s.references.to and not s.references.has_ppo
    assert (s.resources.num_envs, s.resources.cpus_per_trial) == (1, 1)


def test_a_pure_ppo_variant_as_the_reference():
    s = study(variants={'p': {'algo': 'ppo'}, 'c': {}}, references={'ppo': 'p'})
    assert s.references.ppo_variant == 'p' and s.variants['p'].planner is None
    assert s.variants['p'].to_planner == s.variants['c'].planner  # the paper preset = coto train's defaults


@pytest.mark.parametrize('changes, expected', [
    ({'sedes': [0]}, "study: unknown key 'sedes' (closest valid key: 'seeds')"),
    ({'variants': {'a': {'planer': {}}}}, "variants.a: unknown key 'planer' (closest valid key: 'planner')"),
    ({'variants': {'a': {'ppo': {'minibatch_sise': 64}}}},
     "variants.a.ppo: unknown key 'minibatch_sise' (closest valid key: 'minibatch_size')"),
    ({'variants': {'a': {'planner': {'horizon_step': 10}}}},
     "variants.a.planner: unknown key 'horizon_step' (closest valid key: 'horizon_steps')"),
    ({'variants': {'a': {'env': {'episode_step': 10}}}},
     "variants.a.env: unknown key 'episode_step' (closest valid key: 'episode_steps')"),
    ({'variants': {'a': {'planner_preset': 'progres'}}}, "variants.a.planner_preset: unknown preset 'progres' "
                                                         "(closest valid: 'progress'"),
    ({'variants': {'a': {'algo': 'ppo', 'planner_preset': 'paper'}}},
     'variants.a.planner_preset: applies to algo coto-ppo only'),
    ({'variants': {'a': {'ppo': {'n_steps': 0}}}}, 'variants.a.ppo: PPOConfig: n_steps must be >= 1'),
    ({'variants': {'a': {'ppo': {'total_steps': 5}}}}, "variants.a.ppo.total_steps: set by the study's steps"),
    ({'variants': {'a': {'planner': {'horizon_steps': 0}}}}, 'variants.a.planner: PlannerConfig.horizon_steps'),
    ({'variants': {'a': {'rl_margin': -1}}}, 'variants.a.rl_margin: ArbitrationConfig.rl_margin must be in [-0.01, 1.0]'),
    ({'variants': {'a': {'rl_margin': 'wide'}}}, "variants.a.rl_margin: expected a number of metres, got 'wide'"),
    ({'variants': {'a': {'arbitration': 'look-ahead'}}},
     "variants.a.arbitration: ArbitrationConfig.comparison must be one of one-step, lookahead, horizon, got "
     "'look-ahead' (did you mean 'lookahead'?)"),
    ({'variants': {'a': {'arbitration': {'comparison': 'lookahead', 'rl_margn': 0.0}}}},
     "variants.a.arbitration: unknown key 'rl_margn' (closest valid key: 'rl_margin')"),
    ({'variants': {'a': {'arbitration': 'horizon'}}},
     "variants.a.arbitration: 'horizon' is a deployment option (the trainer's environments do not hold the "
     "policy); use 'one-step' or 'lookahead'"),
    ({'variants': {'a': {'algo': 'ppo', 'arbitration': 'lookahead'}}},
     'variants.a.arbitration: applies to algo coto-ppo only'),
    ({'variants': {'a': {'deploy_arbitration': 'horizn'}}},
     "variants.a.deploy_arbitration: ArbitrationConfig.comparison must be one of one-step, lookahead, horizon, "
     "got 'horizn' (did you mean 'horizon'?)"),
    ({'evaluation': {'episode_set': 'tset'}}, "evaluation.episode_set: 'tset' is not one of dev, test (closest valid: "
                                              "'test')"),
    ({'variants': {'a': {'algo': 'ppo', 'deploy_arbitration': 'horizon'}}},
     'variants.a.deploy_arbitration: applies to algo coto-ppo only'),
    ({'budget': 2000}, 'budget: 2000 is beyond steps (1000)'),
    ({'seeds': [0, 0]}, 'seeds: [0, 0] repeats a seed'),
    ({'evaluation': {'trials': 0}}, 'evaluation.trials: must be >= 1'),
    ({'evaluation': {'deterministc': True}}, "evaluation: unknown key 'deterministc' (closest valid key: "
                                             "'deterministic')"),
    ({'references': {'ppo': 'b'}}, "references.ppo: 'b' is not a variant"),
    ({'references': {'ppo': 'a'}}, "references.ppo: variant 'a' has algo coto-ppo"),
    ({'resources': {'cpus': 2}}, "resources: unknown key 'cpus' (closest valid key: 'cpus_per_trial')"),
    ({'variants': {'a b': {}}}, "variants.a b: 'a b' is not a name"),
])
def test_one_line_errors_name_the_place_and_the_closest_key(changes, expected):
    assert expected in error_of(**changes)


def test_a_tie_band_is_a_valid_margin():
    assert study(variants={'a': {'rl_margin': -0.005}}).variants['a'].rl_margin == -0.005


def test_the_lookahead_comparison_reaches_the_trainers_env_kwargs_only_when_chosen():
    chosen = study(variants={'a': {'arbitration': 'lookahead'}, 'b': {}})
    assert chosen.variants['a'].env_kwargs()['comparison'] == 'lookahead'
    assert 'comparison' not in chosen.variants['b'].env_kwargs()   # runs made before the option resume as they are


def test_a_variant_deploys_with_its_training_comparison_unless_it_names_another():
    from coto_cli.study import evaluation_plan

    chosen = study(variants={'a': {'arbitration': 'lookahead', 'deploy_arbitration': 'horizon'},
                             'b': {'arbitration': 'lookahead'},
                             'c': {'arbitration': {'comparison': 'lookahead', 'rl_margin': 0.001},
                                   'deploy_arbitration': {'comparison': 'horizon', 'horizon_replan_steps': 2}}})
    a, b, c = chosen.variants['a'], chosen.variants['b'], chosen.variants['c']
    assert (a.arbitration.comparison, a.deploy_arbitration.comparison, b.deploy_arbitration.comparison) == \
        ('lookahead', 'horizon', 'lookahead')
    assert a.env_kwargs()['comparison'] == 'lookahead'                       # the trainer's rule is unchanged
    assert evaluation_plan(chosen, 'a').arbitration == 'horizon'
    assert evaluation_plan(chosen, 'b').arbitration == 'lookahead'
    # The mapping form: the deployment rule starts from the training one (its margin) and changes what it names.
    assert (c.env_kwargs()['rl_margin'], c.deploy_arbitration.rl_margin) == (0.001, 0.001)
    assert (evaluation_plan(chosen, 'c').arbitration, evaluation_plan(chosen, 'c').horizon_replan_steps) == \
        ('horizon', 2)


def test_closest_key_always_names_one():
    assert closest_key('zzz', ['seeds', 'steps']) in ('seeds', 'steps')


def _cli(args, capsys):
    code = main(['study', *map(str, args)])
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def test_cli_missing_file(tmp_path, capsys):
    code, err = _cli([tmp_path / 'nope.yaml', '--check'], capsys)
    assert code == 2 and err[-1].startswith('coto study: ') and 'nope.yaml: cannot read the study file' in err[-1]


def test_cli_unknown_variant_key_and_bad_yaml(tmp_path, capsys):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump({**BASE, 'variants': {'a': {'ppo': {'lerning_rate': 1e-3}}}}))
    code, err = _cli([bad, '--check'], capsys)
    assert code == 2 and err[-1] == (f"coto study: {bad}: variants.a.ppo: unknown key 'lerning_rate' "
                                     "(closest valid key: 'learning_rate')")
    broken = tmp_path / 'broken.yaml'
    broken.write_text('name: [unclosed\n')
    code, err = _cli([broken, '--check'], capsys)
    assert code == 2 and 'not valid YAML' in err[-1] and len(err) == 1


def test_cli_unknown_preset(tmp_path, capsys):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump({**BASE, 'variants': {'a': {'planner_preset': 'fast'}}}))
    code, err = _cli([bad, '--check'], capsys)
    assert code == 2 and "variants.a.planner_preset: unknown preset 'fast'" in err[-1]


def _tiny_run(run_dir: Path, n_steps: int) -> None:
    from coto_learner.config import PPOConfig
    from coto_learner.train_ppo import train

    train(PPOConfig(n_steps=n_steps, n_minibatches=4, n_epochs=1), run_dir, steps=n_steps, seed=0, progress=False,
          tensorboard=False, plot=False)


def test_cli_refuses_a_trial_directory_holding_another_config(tmp_path, capsys):
    spec = {**BASE, 'out': str(tmp_path / 'study'), 'steps': 64,
            'variants': {'p': {'algo': 'ppo', 'ppo': {'n_steps': 64, 'n_minibatches': 4, 'n_epochs': 2}}}}
    _tiny_run(tmp_path / 'study' / 'p-s0', 64)  # n_epochs 1, not 2
    file = tmp_path / 's.yaml'
    file.write_text(yaml.safe_dump(spec))
    code, err = _cli([file, '--plan'], capsys)
    assert code == 2 and len(err) == 1
    assert err[0] == (f"coto study: {(tmp_path / 'study' / 'p-s0').resolve()} holds another run than trial p-s0: "
                      "ppo.n_epochs is 1 there, 2 in the study")


def test_cli_plan_adopts_a_finished_run_of_the_same_config(tmp_path, capsys):
    spec = {**BASE, 'out': str(tmp_path / 'study'), 'steps': 64,
            'variants': {'p': {'algo': 'ppo', 'ppo': {'n_steps': 64, 'n_minibatches': 4, 'n_epochs': 1}}}}
    _tiny_run(tmp_path / 'study' / 'p-s0', 64)
    file = tmp_path / 's.yaml'
    file.write_text(yaml.safe_dump(spec))
    code, err = _cli([file, '--plan'], capsys)
    assert code == 0 and any('p-s0' in line and 'finished (64 steps)' in line for line in err)


def test_cli_refuses_a_directory_trained_by_another_process(tmp_path, capsys):
    """A `coto train --out DIR` started by hand (here a stand-in with that command line) makes DIR busy."""
    spec = {**BASE, 'out': str(tmp_path / 'study'), 'variants': {'p': {'algo': 'ppo'}}}
    file = tmp_path / 's.yaml'
    file.write_text(yaml.safe_dump(spec))
    (tmp_path / 'study').mkdir()
    # Popen returns once the child has exec'd, so its command line is already the one below.
    stand_in = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)', 'train', '--out', 'p-s0'],
                                cwd=tmp_path / 'study')
    try:
        code, err = _cli([file], capsys)
        assert code == 2
        assert err[-1] == (f"coto study: {(tmp_path / 'study' / 'p-s0').resolve()} is being trained by process "
                           f"{stand_in.pid} (started outside this study): wait for it or stop it, then run the "
                           "study again")
        code, err = _cli([file, '--plan'], capsys)
        assert code == 0 and any(f'busy: trained by pid {stand_in.pid}' in line for line in err)
    finally:
        stand_in.kill()
        stand_in.wait()


def test_plan_shows_every_trial_and_writes_nothing(tmp_path, capsys):
    from coto_cli.main import main

    out = tmp_path / 'smoke'
    assert main(['study', str(REPO / 'studies' / 'smoke.yaml'), '--out', str(out), '--plan']) == 0
    shown = capsys.readouterr().err
    assert '4 trials, 4 to train' in shown and 'coto-s0' in shown and 'ppo-s1' in shown
    assert not out.exists(), sorted(p.name for p in out.rglob('*'))
