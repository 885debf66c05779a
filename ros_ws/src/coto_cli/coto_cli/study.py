"""`coto study STUDY.yaml`: variants x seeds x a step budget, trained by Ray Tune, evaluated, tabulated.

  coto study studies/screen.yaml                  # a local Ray on 127.0.0.1 with this machine's cores
  coto study studies/screen.yaml --address HOST:PORT   # the same study on an existing Ray cluster
  coto study studies/screen.yaml --check          # validate the file only
  coto study studies/screen.yaml --plan           # which trials are new, to resume, finished (trains nothing)
  coto study studies/screen.yaml --skip-training  # evaluate and tabulate what the trials hold now

1. Trials (coto_cli.study_trials): one per variant and seed, an ordinary `coto train` run directory
   ``<out>/<variant>-s<seed>/``. New ones start, ones holding a checkpoint of the same settings resume, finished
   ones (at the budget) are skipped; a directory holding another config is refused. The unfinished trials are
   one Ray Tune experiment (coto_cli.study_ray: a function trainable per trial, reporting every update); stop it
   anywhere and run the same command again: every unfinished trial resumes from its checkpoint.pt.
2. Evaluations (coto_cli.study_eval): every snapshot and final policy, deterministic and/or stochastic, and the
   TO alone with each variant's planner settings, through the cache of `coto table1` / `coto never-worse`
   (``<out>/eval``): nothing is evaluated twice. Each trial evaluates its own policies once trained; what is
   still missing then runs as Ray tasks.
3. The report in ``<out>/report/`` (assembled here from coto_cli.study_report's tables and figures): a table per
   snapshot point, never-worse, curves, each as markdown/CSV/JSON (PNG for figures).

The study's own files are in ``<out>/study/``: the resolved planner settings, each trial's equivalent
`coto train` command (trials.json), locks, and Ray Tune's experiment records (tune/).

Ray stays on this machine unless --address is given: its processes bind to 127.0.0.1, usage statistics and the
dashboard are off, Ray's token authentication of its own processes is on. With --address the study joins an
existing cluster (one of loopback is joined on loopback); Ray's rules for joining apply (RAY_AUTH_MODE=token and
the cluster's token when it uses tokens), and <out> must be on a filesystem that every node mounts at the same
path, with coto installed at the same path on every node.

Resources per trial (``resources:`` in the study) default to one environment and one CPU each, so a 2-core
machine trains two trials at once: measured with bench/study_throughput.py, that spends no more CPU per step
than one trial with two environment workers, and needs no worker processes.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from coto_cli.study_eval import cache_file
from coto_cli.study_ray import evaluate_all, start_ray, train_pending
from coto_cli.study_spec import Study, StudyError, load_study


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description, parser.formatter_class = __doc__, argparse.RawDescriptionHelpFormatter
    parser.add_argument('study', type=Path, metavar='STUDY.yaml', help='the study file (see studies/)')
    parser.add_argument('--address', default=None, metavar='HOST:PORT',
                        help="an existing Ray cluster's address (default: start a local Ray on 127.0.0.1)")
    parser.add_argument('--num-cpus', type=int, default=None,
                        help="CPUs of the local Ray (default: this machine's cores)")
    parser.add_argument('--out', type=Path, default=None, help="the study directory (default: the file's out:)")
    parser.add_argument('--check', action='store_true', help='validate the study file and exit')
    parser.add_argument('--plan', action='store_true', help='show what each trial would do and exit')
    parser.add_argument('--skip-training', action='store_true',
                        help='evaluate and tabulate the trials as they are now (a preliminary report)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bars')


# --- planning ---------------------------------------------------------------------------------------------------
def make_trials(study: Study) -> list:
    from coto_cli.study_eval import planner_file
    from coto_cli.study_trials import make_trial

    trials = []
    for variant in study.variants.values():
        file = (planner_file(study.state_dir, variant.planner)
                if variant.planner is not None and variant.planner_overrides else None)
        trials += [make_trial(study, variant, seed, file) for seed in study.seeds]
    return trials


def plan(study: Study) -> list:
    """The status of every trial; StudyError for a foreign run in a trial directory or a missing reference."""
    from coto_cli.study_trials import inspect_trial

    statuses = [inspect_trial(trial) for trial in make_trials(study)]
    for run_dir in study.references.ppo_runs:
        if not (run_dir / 'checkpoint.pt').is_file() and not (run_dir / 'snapshots').is_dir():
            raise StudyError(f'references.ppo: {run_dir} is not a training run directory (no checkpoint.pt)')
    return statuses


def busy_trials(statuses: list) -> dict[str, int]:
    """Unfinished trials whose directory another process trains now (e.g. a `coto train` started by hand)."""
    from coto_cli.study_trials import processes_training

    busy = {}
    for status in statuses:
        if status.state != 'finished':
            pids = processes_training(status.trial.run_dir)
            if pids:
                busy[status.trial.name] = pids[0]
    return busy


def plan_lines(statuses: list, busy: dict[str, int]) -> list[str]:
    lines = []
    for s in statuses:
        what = {'new': 'new', 'resume': f'resume at {s.env_steps:,} steps',
                'finished': f'finished ({s.env_steps:,} steps)'}[s.state]
        if s.trial.name in busy:
            what = f'busy: trained by pid {busy[s.trial.name]}'
        lines.append(f'  {s.trial.name:<32} {what:<34} {s.trial.run_dir}')
    return lines


def print_plan(study: Study, statuses: list) -> dict[str, int]:
    """What each trial would do, to stderr; returns the trials another process trains now."""
    pending = [s for s in statuses if s.state != 'finished']
    print(f'coto study {study.name}: {len(statuses)} trials, {len(pending)} to train, '
          f'{len(statuses) - len(pending)} finished', file=sys.stderr)
    busy = busy_trials(statuses)
    print('\n'.join(plan_lines(statuses, busy)), file=sys.stderr)
    return busy


def write_trials_file(study: Study, statuses: list) -> None:
    from coto_cli.study_eval import write_json

    write_json(study.state_dir / 'trials.json', [
        {'trial': s.trial.name, 'state': s.state, 'env_steps': s.env_steps, 'run_dir': s.trial.run_dir,
         'command': s.trial.command(),
         'resume_command': f'coto train --resume {s.trial.run_dir} --stop-at {s.trial.budget} '
                           f'--snapshot-every {s.trial.snapshot_every}'}
        for s in statuses])


# --- one driver per study -------------------------------------------------------------------------------------
class StudyLock:
    """One driver per study directory (flock on <state_dir>/study.lock, released by the kernel at death)."""

    def __init__(self, study: Study) -> None:
        self.path = study.state_dir / 'study.lock'

    def __enter__(self) -> 'StudyLock':
        import fcntl
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.handle = self.path.open('a+')
        try:
            fcntl.flock(self.handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.handle.seek(0)
            holder = self.handle.read().strip() or '?'
            self.handle.close()
            raise StudyError(f'another coto study runs on {self.path.parent.parent} (pid {holder})') from None
        self.handle.seek(0)
        self.handle.truncate()
        self.handle.write(f'{os.getpid()}\n')
        self.handle.flush()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.handle.close()


# --- evaluations and the report ----------------------------------------------------------------------------------
def collect_points(study: Study) -> list:
    from coto_cli.study_eval import PPO_REFERENCE, run_points

    points = []
    for variant in study.variants:
        for seed in study.seeds:
            points += run_points(variant, f'{variant}-s{seed}', seed, study.run_dir(variant, seed),
                                 study.snapshot_every, study.budget)
    for run_dir in study.references.ppo_runs:
        points += run_points(PPO_REFERENCE, str(run_dir), None, run_dir, study.snapshot_every, study.budget)
    return points


def evaluation_plan(study: Study, group: str):
    """How the policies of a variant (or of the PPO reference runs) are evaluated."""
    from coto_cli.study_eval import EvaluationPlan, planner_file

    variant = study.variants.get(group)
    modes, trials = study.evaluation.deterministic, study.evaluation.trials
    if variant is not None and variant.algo == 'coto-ppo':
        deploy = variant.deploy_arbitration
        return EvaluationPlan('coto', trials, modes, str(planner_file(study.state_dir, variant.planner)),
                              deploy.rl_margin, deploy.comparison, study.evaluation.episode_set,
                              deploy.horizon_replan_steps)
    return EvaluationPlan('policy', trials, modes, episode_set=study.evaluation.episode_set)


def to_job(study: Study, variant_name: str):
    """The TO alone with the planner settings of a variant (the in-process defaults for a pure-PPO one)."""
    from coto_cli.study_eval import EvalJob, planner_file

    planner = study.variants[variant_name].to_planner
    return EvalJob('to', None, True, study.evaluation.trials, str(planner_file(study.state_dir, planner)),
                   episode_set=study.evaluation.episode_set)


def evaluation_jobs(study: Study, points: list) -> tuple[dict, dict]:
    """(point -> {deterministic: job}, variant -> TO job) for every policy and TO reference."""
    plans = {}
    policy_jobs = {}
    for point in points:
        if point.group not in plans:
            plans[point.group] = evaluation_plan(study, point.group)
        policy_jobs[point] = plans[point.group].jobs(point.policy)
    to_jobs = {name: to_job(study, name) for name in study.variants} if study.references.to else {}
    return policy_jobs, to_jobs


def trial_evaluations(study: Study, pending: list) -> dict[str, dict]:
    """What each pending trial evaluates itself once trained: its own policies, and each TO reference once (by
    the first pending trial of a variant with those planner settings)."""
    cache_dir = str(study.eval_cache_dir.resolve())
    assigned = set()
    evaluations = {}
    for status in pending:
        trial = status.trial
        extra = []
        if study.references.to:
            job = to_job(study, trial.variant)
            if job not in assigned:
                assigned.add(job)
                extra.append(dataclasses.asdict(job))
        evaluations[trial.name] = {'plan': evaluation_plan(study, trial.variant).to_dict(), 'cache_dir': cache_dir,
                                   'extra': extra}
    return evaluations


def wall_time_at(run_dir: Path, env_steps: int) -> float:
    from coto_cli.study_trials import read_progress

    for row in read_progress(run_dir):
        if int(row.get('env_steps', -1)) == env_steps:
            return row.get('time_elapsed', math.nan)
    return math.nan


def build_report(study: Study, points: list, policy_jobs: dict, to_jobs: dict, summaries: dict) -> dict[str, Any]:
    """Tables, never-worse and figures into <out>/report; returns the paths and the tables' rows."""
    from coto_cli.study_eval import PPO_REFERENCE, episode_returns, job_record, write_json
    from coto_cli.study_report import (RunEvaluation, table_note, VariantPoint, json_safe, long_rows,
                                       markdown_table, plot_evaluated_return, plot_training_reward, point_table,
                                       write_csv)

    out = study.report_dir
    out.mkdir(parents=True, exist_ok=True)
    modes = study.evaluation.deterministic

    def run_eval(point, det) -> RunEvaluation:
        summary = summaries[policy_jobs[point][det]]
        run_dir = Path(point.policy).parent.parent if not point.final else Path(point.policy).parent
        return RunEvaluation(point.seed, point.env_steps, summary['reward_mean'], episode_returns(summary),
                             summary.get('policy_share', math.nan), wall_time_at(run_dir, point.env_steps))

    to_eval = {name: RunEvaluation(None, 0, summaries[job]['reward_mean'], episode_returns(summaries[job]))
               for name, job in to_jobs.items()}
    ppo_group = PPO_REFERENCE if study.references.ppo_runs else study.references.ppo_variant
    table_points = sorted({p.point for p in points if p.group in study.variants})
    tables, files = {}, {}
    history_mode = True if True in modes else False
    for table_point in table_points:
        variant_points = []
        for name, variant in study.variants.items():
            mine = [p for p in points if p.group == name and p.point == table_point]
            if not mine:
                continue
            vp = VariantPoint(name, variant.algo, variant.planner_preset)
            vp.runs = {det: [run_eval(p, det) for p in mine] for det in modes}
            if ppo_group is not None and ppo_group != name:
                refs = [p for p in points if p.group == ppo_group and p.point == table_point]
                vp.ppo_reference = {det: [run_eval(p, det) for p in refs] for det in modes}
            if name in to_eval:
                vp.to_reference = to_eval[name]
                vp.history = [(summaries[policy_jobs[p][history_mode]]['reward_mean'], to_eval[name].reward_mean)
                              for p in points if p.group == name and p.point <= table_point]
            variant_points.append(vp)
        rows = point_table(table_point, variant_points)
        stem = out / f'table-{table_point:09d}'
        lines = [f'## {study.name}: {table_point:,} steps', '',
                 *markdown_table(rows, modes, ppo_group is not None, bool(to_eval)), '',
                 table_note(study.evaluation.episode_set, study.evaluation.trials), '']
        stem.with_suffix('.md').write_text('\n'.join(lines))
        write_csv(stem.with_suffix('.csv'), rows)
        write_json(stem.with_suffix('.json'), json_safe({'study': study.name, 'point_steps': table_point,
                                                         'trials': study.evaluation.trials,
                                                         'episode_set': study.evaluation.episode_set, 'rows': rows}))
        tables[table_point] = rows
        files[f'table-{table_point}'] = str(stem.with_suffix('.md'))

    never_rows = [{k: row[k] for k in ('variant', 'algo', 'planner_preset', 'never_worse_share',
                                       'never_worse_worst_gap', 'never_worse_snapshots')}
                  for row in (tables[table_points[-1]] if table_points else [])]
    write_csv(out / 'never_worse.csv', never_rows)
    write_json(out / 'never_worse.json', json_safe(never_rows))
    (out / 'never_worse.md').write_text('\n'.join(never_worse_markdown(study, never_rows)) + '\n')

    curves = training_curves(study)
    ref_curves = [_curve(run_dir, study.budget) for run_dir in study.references.ppo_runs]
    if study.references.ppo_variant:
        ref_curves = []  # the PPO variant is drawn as a variant
    series = plot_training_reward(out / 'training_reward.png', curves, [c for c in ref_curves if c], study.budget)
    write_csv(out / 'training_reward.csv', long_rows(series))
    write_json(out / 'training_reward.json', json_safe(series))

    eval_curves = {det: {name: [] for name in study.variants} for det in modes}
    for name in study.variants:
        for seed in study.seeds:
            mine = [p for p in points if p.group == name and p.seed == seed]
            for det in modes:
                curve = [(p.point, summaries[policy_jobs[p][det]]['reward_mean']) for p in mine]
                if curve:
                    eval_curves[det][name].append(curve)
    ppo_curves = {det: [] for det in modes}
    for run_dir in study.references.ppo_runs:
        mine = [p for p in points if p.group == PPO_REFERENCE and p.run == str(run_dir)]
        for det in modes:
            curve = [(p.point, summaries[policy_jobs[p][det]]['reward_mean']) for p in mine]
            if curve:
                ppo_curves[det].append(curve)
    to_lines = {}
    for name in to_jobs:
        label = f"planner preset {study.variants[name].planner_preset or 'paper'}"
        if study.variants[name].planner_overrides:
            label += f' + {", ".join(sorted(study.variants[name].planner_overrides))}'
        to_lines.setdefault(label, to_eval[name].reward_mean)
    series = plot_evaluated_return(out / 'evaluated_return.png', eval_curves, to_lines, ppo_curves,
                                   study.evaluation.trials, study.budget)
    write_csv(out / 'evaluated_return.csv', long_rows(series))
    write_json(out / 'evaluated_return.json', json_safe(series))

    evaluations = [job_record(job, summaries[job]) for jobs in policy_jobs.values() for job in jobs.values()]
    evaluations += [job_record(job, summaries[job]) for job in to_jobs.values()]
    write_json(out / 'evaluations.json', json_safe(evaluations))
    write_index(study, tables, never_rows, points)
    return {'tables': tables, 'files': files, 'report': str(out / 'README.md')}


def never_worse_markdown(study: Study, rows: list) -> list[str]:
    lines = [f'## {study.name}: never worse than its TO?', '',
             'Over every snapshot of every seed (deterministic evaluation when the study has it): the share at or '
             'above the TO alone with the same planner settings, and the worst gap (snapshot mean minus TO mean).',
             '', '| variant | snapshots | at or above the TO | worst gap [m] |', '|---|---|---|---|']
    for row in rows:
        share, gap = row['never_worse_share'], row['never_worse_worst_gap']
        lines.append(f"| {row['variant']} ({row['algo']}) | {row['never_worse_snapshots']} | "
                     f"{'-' if math.isnan(share) else f'{100 * share:.0f} %'} | "
                     f"{'-' if math.isnan(gap) else f'{gap:+.3f}'} |")
    return lines


def _curve(run_dir: Path, budget: int) -> list[tuple[float, float]]:
    from coto_cli.study_trials import read_progress

    return [(row['env_steps'], row['ep_reward_mean_100']) for row in read_progress(run_dir)
            if row.get('env_steps', math.inf) <= budget * 1.05
            and not math.isnan(row.get('ep_reward_mean_100', math.nan))]


def training_curves(study: Study) -> dict[str, list]:
    curves = {}
    for name in study.variants:
        runs = [_curve(study.run_dir(name, seed), study.budget) for seed in study.seeds]
        curves[name] = [c for c in runs if c]
    return curves


def write_index(study: Study, tables: dict, never_rows: list, points: list) -> None:
    from coto_cli.study_report import markdown_table, table_note

    modes = study.evaluation.deterministic
    has_ppo = study.references.has_ppo
    lines = [f'# Study {study.name}', '',
             f'From `{study.source}`: {len(study.variants)} variants x seeds {list(study.seeds)}, '
             f'{study.budget:,} of {study.steps:,} steps (the lr schedule), a snapshot every '
             f'{study.snapshot_every:,}; {study.evaluation.trials} {study.evaluation.episode_set} evaluation episodes per policy '
             f'({", ".join("deterministic" if m else "stochastic" for m in modes)}). '
             'Each table has a .csv and a .json beside it.', '']
    for point, rows in tables.items():
        lines += [f'## {point:,} steps', '', *markdown_table(rows, modes, has_ppo, study.references.to), '']
    if study.references.ppo_runs:
        covered = {p.point for p in points if p.group != 'ppo reference'}
        refs = {p.point for p in points if p.group == 'ppo reference'}
        missing = sorted(covered - refs)
        if missing:
            lines += [f'The PPO reference runs have no policy at {", ".join(f"{m:,}" for m in missing)} steps '
                      '(train them with --snapshot-every, or give references.ppo as a variant): "-" there.', '']
    lines += [table_note(study.evaluation.episode_set, study.evaluation.trials), '',
              '![training reward](training_reward.png)', '',
              '![evaluated return](evaluated_return.png)', '']
    (study.report_dir / 'README.md').write_text('\n'.join(lines))


# --- the command ----------------------------------------------------------------------------------------------
def _fail(message: str) -> int:
    print(f'coto study: {message}', file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    try:
        study = load_study(args.study, args.out)
    except StudyError as error:
        return _fail(str(error))
    if args.check:
        print(json.dumps({'study': study.name, 'valid': True, 'variants': list(study.variants),
                          'seeds': list(study.seeds),
                          'trials': len(study.variants) * len(study.seeds), 'out': str(study.out)}))
        return 0
    if args.num_cpus is not None and args.num_cpus < 1:
        return _fail(f'--num-cpus must be >= 1, got {args.num_cpus}')
    if args.plan:                      # reads the trial directories, writes nothing (no lock, no trials.json)
        try:
            print_plan(study, plan(study))
        except StudyError as error:
            return _fail(str(error))
        return 0
    try:
        with StudyLock(study):
            return run_study(study, args)
    except StudyError as error:
        return _fail(str(error))


def run_study(study: Study, args: argparse.Namespace) -> int:
    statuses = plan(study)
    write_trials_file(study, statuses)
    busy = print_plan(study, statuses)
    pending = [s for s in statuses if s.state != 'finished']
    if busy:
        name, pid = next(iter(busy.items()))
        run_dir = next(s.trial.run_dir for s in statuses if s.trial.name == name)
        raise StudyError(f'{run_dir} is being trained by process {pid} (started outside this study): wait for it '
                         f'or stop it, then run the study again')
    ray_started = False
    try:
        if pending and not args.skip_training:
            start_ray(study, args.address, args.num_cpus)
            ray_started = True
            errors = train_pending(study, pending, trial_evaluations(study, pending), progress=not args.no_progress)
            if errors:
                for line in errors:
                    print(f'coto study: trial {line}', file=sys.stderr)
                return 1
            unfinished = [s for s in plan(study) if s.state != 'finished']
            if unfinished:
                # What is on disk, which is what a resume starts from (a progress bar shows the last update a
                # trial reported, which its checkpoint may not hold yet).
                where = ', '.join(f'{s.trial.name} at {s.env_steps:,} of {s.trial.budget:,} steps' for s in unfinished)
                print(f'coto study: stopped with {len(unfinished)} trials unfinished ({where}, as checkpointed); '
                      'run the same command again to resume them', file=sys.stderr)
                return 130
        points = collect_points(study)
        policy_jobs, to_jobs = evaluation_jobs(study, points)
        jobs = list(dict.fromkeys([job for per_mode in policy_jobs.values() for job in per_mode.values()]
                                  + list(to_jobs.values())))
        cache_dir = study.eval_cache_dir.resolve()
        missing = {path for path in (cache_file(cache_dir, job) for job in jobs) if not path.is_file()}
        if missing and not ray_started:
            start_ray(study, args.address, args.num_cpus)
            ray_started = True
        summaries = evaluate_all(jobs, cache_dir, progress=not args.no_progress)
    finally:
        if ray_started:
            import ray
            ray.shutdown()
    report = build_report(study, points, policy_jobs, to_jobs, summaries)
    print((study.report_dir / 'README.md').read_text())
    print(json.dumps({'study': study.name, 'report': report['report'], 'tables': list(report['files'].values()),
                      'trials': len(statuses), 'trained_now': 0 if args.skip_training else len(pending),
                      'evaluations': len(jobs), 'evaluated_now': len(missing),
                      'finished': all(s.state == 'finished' for s in plan(study))}))
    return 0


__all__ = ['add_arguments', 'run', 'build_report', 'collect_points', 'plan']
