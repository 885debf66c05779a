"""The trials of a study: ordinary `coto train` run directories, and the Ray Tune trainable that trains one.

A trial is one variant with one seed, trained into ``<out>/<variant>-s<seed>/`` by
:func:`coto_learner.train_ppo.train` in process - exactly what::

    coto train --algo ALGO --steps STEPS --stop-at BUDGET --snapshot-every N --seed SEED --out DIR \\
               [--planner-preset P | --planner-config FILE] [--set key=value ...]

does (:meth:`Trial.command` prints that line). A directory that already holds ``checkpoint.pt`` is resumed,
after :func:`check_saved_run` found its saved config, planner settings, margin, environment and seed equal to
the variant's; one at or past the budget is finished and skipped. So a study adopts runs started by hand,
and any trial can be inspected or extended by hand (``coto train --resume DIR --stop-at ...``).

Ray Tune sees a trial as :func:`train_trial`, a function trainable of its config: it trains in a thread and
reports every update (a row of the run's progress.csv) with ``ray.tune.report``. Its checkpoint is the run
directory's own checkpoint.pt, written after every update: a trial that is stopped anywhere (Ctrl-C, kill,
a lost node) continues from it when the study runs again, bit for bit as `coto train --resume`.
"""
from __future__ import annotations

import csv
import dataclasses
import fcntl
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Optional

from coto_cli.study_spec import Study, StudyError, Variant

#: The keyword arguments of coto_arbiter.coto_env.make_coto_carflagrun that are not CarFlagRunConfig fields.
ARBITER_KWARGS = ('planner', 'rl_margin', 'comparison')

#: Trial states before training.
NEW, RESUME, FINISHED = 'new', 'resume', 'finished'
#: progress.csv columns reported to Ray Tune each update.
REPORTED_COLUMNS = ('update', 'env_steps', 'ep_reward_mean_100', 'policy_share', 'fps', 'time_elapsed')
LOCK_WAIT_S = 60.0


@dataclass(frozen=True)
class Trial:
    """Everything one training run needs, as plain values (it travels to a Ray worker in the Tune config)."""
    variant: str
    seed: int
    run_dir: str            # absolute
    algo: str
    ppo: dict[str, Any]     # PPOConfig.to_dict()
    env_kwargs: dict[str, Any]
    steps: int
    budget: int
    snapshot_every: int
    num_envs: int
    planner_preset: Optional[str] = None
    ppo_overrides: Optional[dict[str, Any]] = None
    planner_file: Optional[str] = None     # resolved planner settings as YAML, when the variant overrides fields

    @property
    def name(self) -> str:
        return f'{self.variant}-s{self.seed}'

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> 'Trial':
        return cls(**data)

    def command(self) -> str:
        """The equivalent `coto train` command line (new run)."""
        parts = ['coto train', f'--algo {self.algo}', f'--steps {self.steps}', f'--stop-at {self.budget}',
                 f'--snapshot-every {self.snapshot_every}', f'--seed {self.seed}', f'--out {self.run_dir}']
        if self.num_envs != 1:
            parts.append(f'--num-envs {self.num_envs}')
        if self.algo == 'coto-ppo':
            if self.planner_file:
                parts.append(f'--planner-config {self.planner_file}')
            elif self.planner_preset:
                parts.append(f'--planner-preset {self.planner_preset}')
            margin = self.env_kwargs.get('rl_margin', 0.0)
            if margin:
                parts.append(f'--rl-margin {margin}')
            if self.env_kwargs.get('comparison', 'one-step') != 'one-step':
                parts.append(f"--arbitration {self.env_kwargs['comparison']}")
        parts += [f'--set {key}={_yaml_scalar(value)}' for key, value in (self.ppo_overrides or {}).items()]
        env = {k: v for k, v in self.env_kwargs.items() if k not in ARBITER_KWARGS}
        if env:
            parts.append('--train-env-config <a YAML file of: ' + ', '.join(f'{k}: {v}' for k, v in env.items()) + '>')
        return ' '.join(parts)


def _yaml_scalar(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(str(v) for v in value) + ']'
    return str(value)


def make_trial(study: Study, variant: Variant, seed: int, planner_file: Optional[Path] = None) -> Trial:
    return Trial(variant=variant.name, seed=seed, run_dir=str(study.run_dir(variant.name, seed).resolve()),
                 algo=variant.algo, ppo=dict(variant.ppo), env_kwargs=variant.env_kwargs(), steps=study.steps,
                 budget=study.budget, snapshot_every=study.snapshot_every, num_envs=study.resources.num_envs,
                 planner_preset=variant.planner_preset, ppo_overrides=dict(variant.ppo_overrides),
                 planner_file=str(planner_file) if planner_file else None)


# --- what a trial directory holds -----------------------------------------------------------------------------
@dataclass(frozen=True)
class TrialStatus:
    trial: Trial
    state: str              # NEW, RESUME or FINISHED
    env_steps: int = 0
    num_envs: Optional[int] = None   # the saved run's (a resumed run keeps its own)


def _normalised_env(env_kwargs: dict[str, Any]) -> tuple[dict[str, Any], Optional[dict[str, Any]], float, str]:
    """(resolved CarFlagRunConfig, resolved PlannerConfig or None, rl margin, comparison) of env kwargs."""
    from coto_planner.config import PlannerConfig
    from coto_sim.car_flag_run import CarFlagRunConfig
    from coto_config.loading import load_dataclass

    env = {k: v for k, v in env_kwargs.items() if k not in ARBITER_KWARGS}
    planner = env_kwargs.get('planner')
    return (dataclasses.asdict(load_dataclass(CarFlagRunConfig, env)),
            PlannerConfig.from_dict(planner).to_dict() if planner else None,
            float(env_kwargs.get('rl_margin', 0.0)), env_kwargs.get('comparison', 'one-step'))


def first_difference(saved: dict[str, Any], wanted: dict[str, Any], prefix: str) -> Optional[str]:
    """'prefix.key is A there, B in the study' for the first key (sorted) whose values differ; None if equal."""
    for key in sorted(set(saved) | set(wanted)):
        a, b = saved.get(key), wanted.get(key)
        if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
            a, b = list(a), list(b)
        if a != b:
            return f'{prefix}.{key} is {a!r} there, {b!r} in the study'
    return None


def check_saved_run(trial: Trial, state: dict[str, Any]) -> None:
    """StudyError (one line) unless the checkpoint ``state`` is a run of exactly this trial's settings."""
    from coto_learner.config import PPOConfig

    where = f"{trial.run_dir} holds another run than trial {trial.name}"
    algo = state.get('metadata', {}).get('algo', 'ppo')
    if algo != trial.algo:
        raise StudyError(f'{where}: algo is {algo} there, {trial.algo} in the study')
    seed = int(state['trainer']['seed'])
    if seed != trial.seed:
        raise StudyError(f'{where}: seed is {seed} there, {trial.seed} in the study')
    difference = first_difference(PPOConfig.from_dict(state['config']).to_dict(),
                                  PPOConfig.from_dict(trial.ppo).to_dict(), 'ppo')
    if difference is None:
        saved_env, saved_planner, saved_margin, saved_comparison = _normalised_env(
            dict(state['trainer']['env_kwargs']))
        env, planner, margin, comparison = _normalised_env(trial.env_kwargs)
        difference = (first_difference(saved_env, env, 'env')
                      or first_difference(saved_planner or {}, planner or {}, 'planner')
                      or (None if saved_margin == margin else
                          f'rl_margin is {saved_margin} there, {margin} in the study')
                      or (None if saved_comparison == comparison else
                          f'arbitration is {saved_comparison} there, {comparison} in the study'))
    if difference is not None:
        raise StudyError(f'{where}: {difference}')


def inspect_trial(trial: Trial) -> TrialStatus:
    """NEW (no checkpoint), RESUME or FINISHED (at or past the budget); StudyError for a foreign run."""
    from coto_learner.checkpoint import CheckpointError, Checkpointer

    checkpointer = Checkpointer(trial.run_dir)
    if not checkpointer.exists():
        return TrialStatus(trial, NEW)
    try:
        state = checkpointer.load()
    except CheckpointError as error:
        raise StudyError(str(error)) from None
    check_saved_run(trial, state)
    env_steps = int(state['algorithm']['env_steps'])
    num_envs = int(state['trainer']['num_envs'])
    return TrialStatus(trial, FINISHED if env_steps >= trial.budget else RESUME, env_steps, num_envs)


# --- who else trains a directory --------------------------------------------------------------------------------
def processes_training(run_dir: str | Path) -> list[int]:
    """Pids of other processes whose command line trains ``run_dir`` (``--out DIR`` or ``--resume DIR``).

    Catches runs started by hand (`coto train`, runs/screen/launch.sh) before a study trains the same
    directory; trials of studies also hold :func:`run_dir_lock`.
    """
    target = Path(run_dir).resolve()
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            args = (entry / 'cmdline').read_bytes().decode(errors='replace').split('\0')
            cwd = Path(os.readlink(entry / 'cwd'))
        except OSError:
            continue
        if 'train' not in ' '.join(args):
            continue
        for flag, value in zip(args, args[1:]):
            if flag in ('--out', '--resume') and value and (cwd / value).resolve() == target:
                found.append(int(entry.name))
                break
    return found


class run_dir_lock:
    """An exclusive flock on ``<lock_dir>/<trial>.lock`` while a trial trains; waits up to ``wait_s``.

    The kernel drops the lock when its holder dies, so a study killed with SIGKILL never leaves it behind;
    the wait covers a killed study's trial processes that take a moment to exit.
    """

    def __init__(self, lock_path: str | Path, wait_s: float = LOCK_WAIT_S) -> None:
        self.path = Path(lock_path)
        self.wait_s = wait_s
        self._handle = None

    def __enter__(self) -> 'run_dir_lock':
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._handle = self.path.open('a+')
        deadline = time.monotonic() + self.wait_s
        while True:
            try:
                fcntl.flock(self._handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    self._handle.close()
                    raise StudyError(f'{self.path}: another process is training this trial') from None
                time.sleep(0.5)
        self._handle.seek(0)
        self._handle.truncate()
        self._handle.write(f'{os.getpid()}\n')
        self._handle.flush()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()


# --- training one trial -----------------------------------------------------------------------------------------
def train_kwargs(trial: Trial, resume: bool) -> dict[str, Any]:
    """The arguments of coto_learner.train_ppo.train for this trial, as `coto train` computes them."""
    from coto_learner.config import PPOConfig

    if trial.algo == 'coto-ppo':
        from coto_arbiter.coto_env import make_coto_carflagrun as factory
    else:
        from coto_learner.envs import make_carflagrun as factory
    return {'config': PPOConfig.from_dict(trial.ppo), 'out_dir': Path(trial.run_dir), 'steps': trial.steps,
            'seed': trial.seed, 'resume': resume, 'num_envs': trial.num_envs, 'env_factory': factory,
            'env_kwargs': dict(trial.env_kwargs), 'algo_name': trial.algo, 'progress': False,
            'snapshot_every': trial.snapshot_every, 'stop_at_steps': trial.budget}


def read_progress(run_dir: str | Path) -> list[dict[str, float]]:
    """The rows of a run's progress.csv as numbers (NaN for blanks); [] before the first update."""
    path = Path(run_dir) / 'progress.csv'
    try:
        with path.open(newline='') as handle:
            rows = list(csv.DictReader(handle))
    except FileNotFoundError:
        return []
    return [{key: _number(value) for key, value in row.items() if key is not None} for row in rows]


def _number(text: Optional[str]) -> float:
    try:
        return float(text) if text not in (None, '') else math.nan
    except ValueError:
        return math.nan


class TrainingThread(threading.Thread):
    """coto_learner's trainer in a thread, so the trainable's own thread can report each update to Tune."""

    def __init__(self, trial: Trial, resume: bool) -> None:
        super().__init__(name=f'train-{trial.name}', daemon=True)
        self.trial, self.resume = trial, resume
        self.summary: Optional[dict[str, Any]] = None
        self.error: Optional[BaseException] = None

    def run(self) -> None:
        from coto_learner.train_ppo import train
        try:
            self.summary = train(**train_kwargs(self.trial, self.resume))
        except BaseException as error:  # noqa: BLE001 - handed to the trainable's thread, which raises it
            self.error = error


def progress_metrics(trial: Trial, row: dict[str, float]) -> dict[str, Any]:
    metrics = {key: row.get(key, math.nan) for key in REPORTED_COLUMNS}
    metrics.update(trial=trial.name, variant=trial.variant, seed=trial.seed, budget=trial.budget,
                   checkpoint=str(Path(trial.run_dir) / 'checkpoint.pt'))
    return metrics


def new_rows(run_dir: str, after_update: float) -> Iterator[dict[str, float]]:
    for row in read_progress(run_dir):
        if row.get('update', math.nan) > after_update:
            yield row


def train_trial(config: dict[str, Any]) -> None:
    """Ray Tune function trainable: train (or resume, or skip) one trial, reporting every update, then evaluate
    its policies.

    ``config['trial']`` is :meth:`Trial.to_dict` plus ``evaluation`` (coto_cli.study.trial_evaluations);
    ``config['lock_dir']`` where its lock lives.
    """
    from ray import tune

    trial_config = dict(config['trial'])
    evaluation = trial_config.pop('evaluation', None)
    trial = Trial.from_dict(trial_config)
    with run_dir_lock(Path(config['lock_dir']) / f'{trial.name}.lock'):
        others = processes_training(trial.run_dir)
        if others:
            raise StudyError(f'{trial.run_dir} is being trained by process(es) {others}: stop them or wait')
        status = inspect_trial(trial)
        # Rows past the checkpoint (an update logged, then killed before its checkpoint) are redone.
        rows = [row for row in read_progress(trial.run_dir) if row.get('env_steps', 0) <= status.env_steps]
        last_update = rows[-1]['update'] if rows and status.state != NEW else 0.0
        if status.state != NEW:
            tune.report(progress_metrics(trial, rows[-1] if rows else {'env_steps': status.env_steps}))
        if status.state != FINISHED:
            train_reporting(trial, status, last_update, tune.report)
        if evaluation is not None:
            evaluate_own_policies(trial, evaluation, tune.report)


def train_reporting(trial: Trial, status: TrialStatus, last_update: float, report: Any) -> None:
    """Train (or resume) the trial in a thread; report each new row of its progress.csv from this thread."""
    thread = TrainingThread(trial, resume=status.state == RESUME)
    thread.start()
    while thread.is_alive():
        thread.join(timeout=1.0)
        for row in new_rows(trial.run_dir, last_update):
            last_update = row['update']
            report(progress_metrics(trial, row))
    for row in new_rows(trial.run_dir, last_update):
        report(progress_metrics(trial, row))
    if thread.error is not None:
        raise thread.error


def evaluate_own_policies(trial: Trial, evaluation: dict[str, Any], report: Any) -> None:
    """Evaluate the trial's snapshots and final policy (and any TO reference assigned to it) on its own CPU,
    through the shared cache, reporting each evaluation done."""
    from coto_cli.study_eval import EvalJob, EvaluationPlan, evaluate_run

    last = read_progress(trial.run_dir)[-1:] or [{'env_steps': 0}]

    def progress(done: int, total: int) -> None:
        report({**progress_metrics(trial, last[0]), 'evaluated': done, 'evaluations': total})

    evaluate_run(trial.variant, trial.name, trial.seed, Path(trial.run_dir), trial.snapshot_every, trial.budget,
                 EvaluationPlan.from_dict(evaluation['plan']), evaluation['cache_dir'],
                 tuple(EvalJob(**job) for job in evaluation['extra']), report=progress)
