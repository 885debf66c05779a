"""Evaluations of a study: every snapshot and final policy, and each TO reference, through coto_cli.eval_cache.

The policies of a run are its ``snapshots/policy-<steps>.pt`` and, when the run stopped at the budget, its
``policy.pt``. Each is placed at a table point: the multiple of ``snapshot_every`` it was saved for (a snapshot
is kept at the first update that passes a multiple, e.g. 51,200 steps for 50,000 with 2,048-step updates), or
the budget for the final policy. Evaluations go through :func:`coto_cli.eval_cache.cached_evaluate` - the code
path and cache of `coto table1` and `coto never-worse`, keyed by the policy file's SHA-256 and every setting -
on the held-out evaluation seeds, so nothing is evaluated twice. A trial evaluates its own policies right
after training (:func:`evaluate_run`, on its CPU, in its warm process); whatever is still missing afterwards
(trials found finished, PPO reference runs given by directory) runs as Ray tasks of one CPU each.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

#: Group name of the pure-PPO reference runs given by directory.
PPO_REFERENCE = 'ppo reference'


@dataclass(frozen=True)
class PolicyPoint:
    """One policy of one run, placed at a table point."""
    group: str               # the variant, or PPO_REFERENCE
    run: str                 # the trial's name or the reference directory
    seed: Optional[int]
    point: int               # the table point [environment steps]
    env_steps: int           # the steps the policy was trained for
    policy: str
    final: bool


@dataclass(frozen=True)
class EvalJob:
    """One cached evaluation: `coto evaluate --mode MODE ...` over the study's trials."""
    mode: str                # 'coto', 'policy' (old name: 'ppo') or 'to'
    policy: Optional[str]
    deterministic: bool
    trials: int
    planner_file: Optional[str] = None   # resolved PlannerConfig as YAML (modes coto and to)
    rl_margin: float = 0.0               # mode coto
    arbitration: str = 'one-step'        # mode coto: the comparison
    episode_set: str = 'dev'             # coto_sim.rollout.EPISODE_SETS
    horizon_replan_steps: int = 1        # mode coto, comparison horizon

    def config(self):
        """The EvaluationConfig of this job (coto_arbiter.evaluation)."""
        from coto_arbiter.arbitration_config import ArbitrationConfig
        from coto_arbiter.evaluation import EvaluationConfig
        from coto_config.loading import load_dataclass
        from coto_planner.config import PlannerConfig
        from coto_planner.evaluation import in_process_planner_config
        from coto_sim.rollout import EvaluationEpisodes

        arbitration = ArbitrationConfig(mode=self.mode)
        if arbitration.arbitrates:
            arbitration = ArbitrationConfig(mode=self.mode, comparison=self.arbitration, rl_margin=self.rl_margin,
                                            horizon_replan_steps=self.horizon_replan_steps)
        planner = (load_dataclass(PlannerConfig, self.planner_file) if self.planner_file is not None
                   else in_process_planner_config())
        return EvaluationConfig(arbitration, EvaluationEpisodes(self.episode_set, self.trials),
                                self.policy if arbitration.arbiter_mode.needs_policy else None,
                                self.deterministic or self.mode == 'to', planner)


@dataclass(frozen=True)
class EvaluationPlan:
    """How the policies of one run are evaluated: everything an EvalJob needs but the policy file."""
    mode: str                            # 'coto' (a CoTO-PPO policy with its TO) or 'policy' (the policy alone)
    trials: int
    deterministic: tuple[bool, ...]
    planner_file: Optional[str] = None   # mode coto
    rl_margin: float = 0.0               # mode coto
    arbitration: str = 'one-step'        # mode coto
    episode_set: str = 'dev'
    horizon_replan_steps: int = 1        # mode coto, comparison horizon

    def jobs(self, policy: str) -> dict[bool, EvalJob]:
        return {det: EvalJob(self.mode, policy, det, self.trials, self.planner_file, self.rl_margin,
                             self.arbitration, self.episode_set, self.horizon_replan_steps)
                for det in self.deterministic}

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> 'EvaluationPlan':
        return cls(**{**data, 'deterministic': tuple(data['deterministic'])})


def evaluate_run(group: str, run: str, seed: Optional[int], run_dir: Path, snapshot_every: int, budget: int,
                 plan: EvaluationPlan, cache_dir: str, extra: tuple[EvalJob, ...] = (),
                 report: Optional[Callable[[int, int], None]] = None) -> int:
    """Evaluate (or find cached) every policy point of one run, and ``extra`` jobs, in this process; a trial does
    this for its own policies right after training, on its own CPU. Returns the number of evaluations."""
    points = run_points(group, run, seed, run_dir, snapshot_every, budget)
    jobs = [job for point in points for job in plan.jobs(point.policy).values()] + list(extra)
    for done, job in enumerate(jobs, start=1):
        evaluate_job(cache_dir, job)
        if report is not None:
            report(done, len(jobs))
    return len(jobs)


def point_of(env_steps: int, snapshot_every: int) -> int:
    """The table point of a snapshot saved at ``env_steps``: the multiple of snapshot_every it passed."""
    return env_steps // snapshot_every * snapshot_every if snapshot_every else env_steps


def run_points(group: str, run: str, seed: Optional[int], run_dir: Path, snapshot_every: int,
               budget: int) -> list[PolicyPoint]:
    """The policies of one run at table points up to ``budget``: its snapshots, and its final policy when the
    run stopped at the budget and no snapshot stands there."""
    from coto_learner.checkpoint import CheckpointError, Checkpointer

    checkpointer = Checkpointer(run_dir)
    points = {}
    for env_steps, path in checkpointer.snapshots():
        point = point_of(env_steps, snapshot_every)
        if point <= budget and point not in points:
            points[point] = PolicyPoint(group, run, seed, point, env_steps, str(path.resolve()), False)
    if budget not in points and checkpointer.exists() and checkpointer.policy_path.is_file():
        try:
            state = checkpointer.load()
        except CheckpointError:
            state = None
        if state is not None:
            env_steps = int(state['algorithm']['env_steps'])
            update = int(state['config']['n_steps'])
            if env_steps - update < budget <= env_steps:  # stopped by this budget, not extended past it
                points[budget] = PolicyPoint(group, run, seed, budget, env_steps,
                                             str(checkpointer.policy_path.resolve()), True)
    return [points[p] for p in sorted(points)]


def planner_file(state_dir: Path, planner: dict[str, Any]) -> Path:
    """The resolved planner settings written once as YAML (named by their hash) for --planner-config."""
    import yaml

    text = yaml.safe_dump(dict(planner), sort_keys=True)
    path = Path(state_dir) / f'planner-{hashlib.sha256(text.encode()).hexdigest()[:10]}.yaml'
    if not path.is_file() or path.read_text() != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix('.tmp')
        tmp.write_text(text)
        tmp.replace(path)
    return path.resolve()


def evaluate_job(cache_dir: str, job: EvalJob) -> dict[str, Any]:
    """One evaluation, from the cache or run now (in a Ray worker or in this process)."""
    from coto_cli.eval_cache import cached_evaluate

    return cached_evaluate(Path(cache_dir), job.config(), need_episodes=True)


def cache_file(cache_dir: Path, job: EvalJob) -> Path:
    from coto_cli.eval_cache import cache_path

    return cache_path(Path(cache_dir), job.config())


def run_evaluations(jobs: list[EvalJob], cache_dir: Path, submit: Optional[Callable[[EvalJob], Any]] = None,
                    wait: Optional[Callable[[list[Any]], tuple[list[Any], list[Any]]]] = None,
                    fetch: Optional[Callable[[Any], dict[str, Any]]] = None,
                    progress: bool = True) -> dict[EvalJob, dict[str, Any]]:
    """Every job's summary. Cached ones are read here; the rest go to ``submit`` (a Ray task each; without it,
    evaluated in this process), each distinct cache file once."""
    from tqdm.auto import tqdm

    by_file: dict[Path, list[EvalJob]] = {}
    for job in dict.fromkeys(jobs):
        by_file.setdefault(cache_file(cache_dir, job), []).append(job)
    results: dict[EvalJob, dict[str, Any]] = {}
    missing = []
    for path, same in by_file.items():
        if path.is_file():
            summary = evaluate_job(str(cache_dir), same[0])
            results.update({job: summary for job in same})
        else:
            missing.append(same)
    with tqdm(total=len(missing), disable=not progress or not missing, unit='evaluation',
              desc='evaluating policies') as bar:
        if submit is None:
            for same in missing:
                summary = evaluate_job(str(cache_dir), same[0])
                results.update({job: summary for job in same})
                bar.update(1)
            return results
        pending = {submit(same[0]): same for same in missing}
        while pending:
            done, _ = wait(list(pending))
            for ref in done:
                same = pending.pop(ref)
                summary = fetch(ref)
                results.update({job: summary for job in same})
                bar.update(1)
    return results


def episode_returns(summary: dict[str, Any]) -> dict[int, float]:
    """Evaluation seed -> episode return [m] of one evaluation."""
    return {int(e['seed']): float(e['episode_return']) for e in summary['episodes']}


def job_record(job: EvalJob, summary: dict[str, Any]) -> dict[str, Any]:
    return {**dataclasses.asdict(job), 'reward_mean': summary['reward_mean'], 'reward_std': summary['reward_std'],
            'policy_share': summary.get('policy_share'), 'cache': summary.get('cache')}


def write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + '.tmp')
    tmp.write_text(json.dumps(data, indent=2, default=str) + '\n')
    tmp.replace(path)
