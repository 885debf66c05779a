"""The study file of `coto study`: a typed, validated description of variants x seeds x a step budget.

A study YAML (see studies/screen.yaml)::

    name: screen                 # letters, digits, - _ .
    out: runs/screen             # trial directories <out>/<variant>-s<seed>/ (relative to the current directory)
    algo: coto-ppo               # default algorithm of the variants: ppo | coto-ppo
    steps: 300000                # the learning-rate schedule's length (PPOConfig.total_steps)
    budget: 150000               # stop there, resumably (default: steps)
    snapshot_every: 50000        # keep and evaluate the policy every this many steps (0: the final one only)
    seeds: [0, 1]
    evaluation: {trials: 30, deterministic: [true, false], episode_set: dev}   # evaluation episodes per policy
                                 # (dev: screen and tune; test: the claims, coto_sim.rollout.EPISODE_SETS)
    references:
      ppo: [results/seeds/ppo-s1]   # pure-PPO run directories, or the name of a variant with algo: ppo
      to: true                      # the TO alone with each variant's planner settings
    resources: {num_envs: 1, cpus_per_trial: 1}   # per trial (default: measured, bench/study_throughput.py)
    variants:
      NAME:
        algo: coto-ppo           # optional, overrides the study's
        planner_preset: paper    # coto_planner/presets/NAME.yaml (coto-ppo only)
        planner: {...}           # PlannerConfig fields over the preset (coto-ppo only)
        arbitration: {comparison: lookahead, rl_margin: 0.0}   # the rule it trains with (coto-ppo only; the
                                 # ArbitrationConfig fields but the mode: comparison one-step | lookahead, rl_margin)
        deploy_arbitration: {comparison: horizon}   # the rule its policies are evaluated with (default: the
                                 # training one; any comparison). A bare name is the comparison: `arbitration:
                                 # lookahead`; `rl_margin: M` beside them sets the margin of both
        ppo: {...}               # PPOConfig fields
        env: {...}               # CarFlagRunConfig fields of the training environment

Every key is checked against the typed configs the rest of coto uses (PPOConfig, PlannerConfig,
CarFlagRunConfig, the planner presets); a mistake is one :class:`StudyError` line naming where it is and the
closest valid key. :func:`load_study` is pure apart from reading the file: it touches no run directory.
"""
from __future__ import annotations

import dataclasses
import difflib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Optional

ALGORITHMS = ('ppo', 'coto-ppo')
NAME_PATTERN = re.compile(r'^[A-Za-z0-9][A-Za-z0-9_.-]*$')

#: How trials share the machine unless the study says otherwise: chosen by measurement (bench/study_throughput.py).
DEFAULT_NUM_ENVS = 1
DEFAULT_CPUS_PER_TRIAL = 1


class StudyError(ValueError):
    """A study file or a trial directory that does not fit it. The message is one line."""


def closest_key(key: str, valid: Any) -> str:
    """The valid key most like ``key`` (difflib's ratio), for 'did you mean' messages."""
    candidates = sorted(valid)
    matches = difflib.get_close_matches(str(key), candidates, n=1, cutoff=0.0)
    return matches[0] if matches else (candidates[0] if candidates else '')


def check_keys(where: str, data: Mapping[str, Any], valid: Any) -> None:
    """StudyError for the first key of ``data`` that is not in ``valid``, naming the closest valid one."""
    for key in data:
        if key not in valid:
            raise StudyError(f'{where}: unknown key {key!r} (closest valid key: {closest_key(key, valid)!r})')


def _mapping(where: str, value: Any) -> Mapping[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise StudyError(f'{where}: expected a mapping, got {type(value).__name__} {value!r}')
    return value


def _integer(where: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise StudyError(f'{where}: expected an integer, got {value!r}')
    if value < minimum:
        raise StudyError(f'{where}: must be >= {minimum}, got {value}')
    return int(value)


def _name(where: str, value: Any) -> str:
    if not isinstance(value, str) or not NAME_PATTERN.match(value):
        raise StudyError(f'{where}: {value!r} is not a name (letters, digits, - _ . ; it names directories)')
    return value


# --- the typed study -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Variant:
    """One variant, resolved: the configs its trials train with."""
    name: str
    algo: str
    ppo: dict[str, Any]                     # PPOConfig.to_dict(), total_steps = the study's steps
    ppo_overrides: dict[str, Any]           # as written (for the equivalent `coto train --set` line)
    planner_preset: Optional[str]           # coto-ppo only
    planner_overrides: dict[str, Any]       # PlannerConfig fields over the preset, as written
    planner: Optional[dict[str, Any]]       # resolved PlannerConfig fields (coto-ppo); None for ppo
    env: dict[str, Any]                     # CarFlagRunConfig overrides of the training environment
    arbitration: Any = None                 # ArbitrationConfig it trains with (coto-ppo; None: the default)
    deploy_arbitration: Any = None          # ArbitrationConfig its policies are evaluated with (None: arbitration)

    def __post_init__(self) -> None:
        from coto_arbiter.arbitration_config import ArbitrationConfig

        if self.arbitration is None:
            object.__setattr__(self, 'arbitration', ArbitrationConfig())
        if self.deploy_arbitration is None:
            object.__setattr__(self, 'deploy_arbitration', self.arbitration)

    @property
    def rl_margin(self) -> float:
        """The margin it trains with [m]."""
        return self.arbitration.rl_margin

    @property
    def to_planner(self) -> dict[str, Any]:
        """The planner settings of this variant's TO reference (the in-process defaults for a pure-PPO one)."""
        return self.planner if self.planner is not None else default_planner()

    def env_kwargs(self) -> dict[str, Any]:
        """The environment factory's keyword arguments, as `coto train` stores them in its checkpoint."""
        kwargs = dict(self.env)
        if self.algo == 'coto-ppo':
            kwargs.update(planner=dict(self.planner), rl_margin=float(self.arbitration.rl_margin))
            if self.arbitration.comparison != 'one-step':
                kwargs['comparison'] = self.arbitration.comparison  # as `coto train --comparison` stores it
        return kwargs


@dataclass(frozen=True)
class Evaluation:
    trials: int
    deterministic: tuple[bool, ...]          # (True,), (False,) or (True, False)
    episode_set: str = 'dev'                 # coto_sim.rollout.EPISODE_SETS: dev (screen, tune) or test (claims)


@dataclass(frozen=True)
class References:
    ppo_runs: tuple[Path, ...] = ()          # pure-PPO run directories given by path
    ppo_variant: Optional[str] = None        # or a variant of the study with algo ppo
    to: bool = True

    @property
    def has_ppo(self) -> bool:
        return bool(self.ppo_runs) or self.ppo_variant is not None


@dataclass(frozen=True)
class Resources:
    num_envs: int = DEFAULT_NUM_ENVS          # environments per trial (one worker process each when > 1)
    cpus_per_trial: int = DEFAULT_CPUS_PER_TRIAL  # Ray CPUs reserved per trial


@dataclass(frozen=True)
class Study:
    name: str
    source: Path
    out: Path
    steps: int
    budget: int
    snapshot_every: int
    seeds: tuple[int, ...]
    evaluation: Evaluation
    references: References
    resources: Resources
    variants: dict[str, Variant] = field(default_factory=dict)
    cache_dir: Optional[Path] = None

    @property
    def eval_cache_dir(self) -> Path:
        return self.cache_dir if self.cache_dir is not None else self.out / 'eval'

    @property
    def report_dir(self) -> Path:
        return self.out / 'report'

    @property
    def state_dir(self) -> Path:
        """The study's own files beside the trials: resolved configs, locks, Ray Tune's records."""
        return self.out / 'study'

    def run_dir(self, variant: str, seed: int) -> Path:
        return self.out / f'{variant}-s{seed}'


TOP_KEYS = ('name', 'out', 'algo', 'steps', 'budget', 'snapshot_every', 'seeds', 'evaluation', 'references',
            'resources', 'variants', 'cache_dir')
VARIANT_KEYS = ('algo', 'planner_preset', 'planner', 'rl_margin', 'arbitration', 'deploy_arbitration', 'ppo', 'env')
PLANNER_ONLY_KEYS = ('planner_preset', 'planner', 'rl_margin', 'arbitration', 'deploy_arbitration')


def default_planner() -> dict[str, Any]:
    """The in-process planner of `coto train --algo coto-ppo` with no planner option (the paper preset)."""
    from coto_planner.evaluation import in_process_planner_config

    return dataclasses.asdict(in_process_planner_config())


def resolve_planner(where: str, preset: Optional[str], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """PlannerConfig defaults < preset < overrides, with the in-process rule of `coto train`: no wall-clock
    deadline (coto_planner.evaluation.IN_PROCESS_TIME_BUDGET_S) unless the variant sets time_budget_s."""
    from coto_planner.evaluation import IN_PROCESS_TIME_BUDGET_S
    from coto_planner.config import PlannerConfig
    from coto_planner.evaluation import load_preset, preset_names

    if preset is not None:
        names = preset_names()
        if preset not in names:
            raise StudyError(f'{where}.planner_preset: unknown preset {preset!r} (closest valid: '
                             f'{closest_key(preset, names)!r}; known: {", ".join(names)})')
    check_keys(f'{where}.planner', overrides, {f.name for f in dataclasses.fields(PlannerConfig)})
    try:
        config = PlannerConfig.from_dict(load_preset(preset)) if preset else PlannerConfig()
        values = dict(overrides)
        values.setdefault('time_budget_s', IN_PROCESS_TIME_BUDGET_S)
        config = PlannerConfig.from_dict(values, base=config)
    except (TypeError, ValueError) as error:
        raise StudyError(f'{where}.planner: {error}') from None
    return dataclasses.asdict(config)


def resolve_ppo(where: str, overrides: Mapping[str, Any], steps: int) -> dict[str, Any]:
    from coto_learner.config import PPOConfig

    check_keys(f'{where}.ppo', overrides, {f.name for f in dataclasses.fields(PPOConfig)})
    if 'total_steps' in overrides:
        raise StudyError(f"{where}.ppo.total_steps: set by the study's steps ({steps}), not per variant")
    try:
        return PPOConfig.from_dict({**overrides, 'total_steps': steps}).to_dict()
    except ValueError as error:
        raise StudyError(f'{where}.ppo: {error}') from None


def resolve_env(where: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    from coto_sim.car_flag_run import CarFlagRunConfig
    from coto_config.loading import load_dataclass

    check_keys(f'{where}.env', overrides, {f.name for f in dataclasses.fields(CarFlagRunConfig)})
    try:
        load_dataclass(CarFlagRunConfig, dict(overrides))
    except (TypeError, ValueError) as error:
        raise StudyError(f'{where}.env: {error}') from None
    return dict(overrides)


def parse_variant(name: str, raw: Any, default_algo: str, steps: int) -> Variant:
    where = f'variants.{name}'
    data = _mapping(where, raw)
    check_keys(where, data, VARIANT_KEYS)
    algo = data.get('algo', default_algo)
    if algo not in ALGORITHMS:
        raise StudyError(f'{where}.algo: {algo!r} is not one of {", ".join(ALGORITHMS)}')
    if algo == 'ppo':
        misplaced = [key for key in PLANNER_ONLY_KEYS if key in data]
        if misplaced:
            raise StudyError(f'{where}.{misplaced[0]}: applies to algo coto-ppo only (this variant is pure PPO)')
    planner_overrides = dict(_mapping(f'{where}.planner', data.get('planner')))
    preset = data.get('planner_preset')
    if preset is not None and not isinstance(preset, str):
        raise StudyError(f'{where}.planner_preset: expected a preset name, got {preset!r}')
    rl_margin = data.get('rl_margin', 0.0)
    if isinstance(rl_margin, bool) or not isinstance(rl_margin, (int, float)):
        raise StudyError(f'{where}.rl_margin: expected a number of metres, got {rl_margin!r}')
    from coto_arbiter.arbitration_config import ArbitrationConfig
    try:
        base = ArbitrationConfig(rl_margin=float(rl_margin))   # the arbitration's own rule (a tie band <= 1 cm)
    except ValueError as error:
        raise StudyError(f'{where}.rl_margin: {error}') from None
    arbitration = parse_arbitration(f'{where}.arbitration', data.get('arbitration'), base)
    if arbitration.rule().needs_policy:
        raise StudyError(f"{where}.arbitration: '{arbitration.comparison}' is a deployment option (the trainer's "
                         "environments do not hold the policy); use 'one-step' or 'lookahead'")
    deploy_arbitration = parse_arbitration(f'{where}.deploy_arbitration', data.get('deploy_arbitration'), arbitration)
    ppo_overrides = dict(_mapping(f'{where}.ppo', data.get('ppo')))
    return Variant(
        name=name, algo=algo, ppo=resolve_ppo(where, ppo_overrides, steps), ppo_overrides=ppo_overrides,
        planner_preset=preset if algo == 'coto-ppo' else None, planner_overrides=planner_overrides,
        planner=resolve_planner(where, preset, planner_overrides) if algo == 'coto-ppo' else None,
        env=resolve_env(where, _mapping(f'{where}.env', data.get('env'))),
        arbitration=arbitration, deploy_arbitration=deploy_arbitration)


#: The ArbitrationConfig fields a variant sets (the mode is the algorithm's: coto-ppo arbitrates).
ARBITRATION_KEYS = ('comparison', 'rl_margin', 'horizon_replan_steps')


def parse_arbitration(where: str, raw: Any, base: Any) -> Any:
    """An ArbitrationConfig over ``base``: from a comparison's name, or a mapping of its fields."""
    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_config.loading import load_dataclass

    if raw is None:
        return base
    values = {'comparison': raw} if isinstance(raw, str) else dict(_mapping(where, raw))
    check_keys(where, values, ARBITRATION_KEYS)
    try:
        return load_dataclass(ArbitrationConfig, values, base=base)
    except ValueError as error:
        raise StudyError(f'{where}: {error}') from None


def parse_evaluation(raw: Any) -> Evaluation:
    data = _mapping('evaluation', raw)
    check_keys('evaluation', data, ('trials', 'deterministic', 'episode_set'))
    trials = _integer('evaluation.trials', data.get('trials', 30), 1)
    from coto_sim.rollout import EPISODE_SETS
    episode_set = data.get('episode_set', 'dev')
    if episode_set not in EPISODE_SETS:
        raise StudyError(f'evaluation.episode_set: {episode_set!r} is not one of {", ".join(EPISODE_SETS)} '
                         f'(closest valid: {closest_key(str(episode_set), EPISODE_SETS)!r})')
    modes = data.get('deterministic', [True, False])
    modes = [modes] if isinstance(modes, bool) else modes
    if not isinstance(modes, list) or not modes or not all(isinstance(m, bool) for m in modes):
        raise StudyError(f'evaluation.deterministic: expected true, false or a list of them, got {modes!r}')
    return Evaluation(trials, tuple(sorted(set(modes), reverse=True)), episode_set)


def parse_references(raw: Any, variants: Mapping[str, Variant]) -> References:
    data = _mapping('references', raw)
    check_keys('references', data, ('ppo', 'to'))
    to = data.get('to', True)
    if not isinstance(to, bool):
        raise StudyError(f'references.to: expected true or false, got {to!r}')
    ppo = data.get('ppo')
    if ppo is None:
        return References(to=to)
    if isinstance(ppo, str):
        if ppo not in variants:
            raise StudyError(f'references.ppo: {ppo!r} is not a variant (closest: {closest_key(ppo, variants)!r}); '
                             'give a variant name or a list of run directories')
        if variants[ppo].algo != 'ppo':
            raise StudyError(f'references.ppo: variant {ppo!r} has algo {variants[ppo].algo}, a PPO reference '
                             'needs algo: ppo')
        return References(ppo_variant=ppo, to=to)
    if not isinstance(ppo, list) or not ppo or not all(isinstance(p, str) for p in ppo):
        raise StudyError(f'references.ppo: expected a variant name or a list of run directories, got {ppo!r}')
    return References(ppo_runs=tuple(Path(p) for p in ppo), to=to)


def parse_resources(raw: Any) -> Resources:
    data = _mapping('resources', raw)
    check_keys('resources', data, ('num_envs', 'cpus_per_trial'))
    return Resources(num_envs=_integer('resources.num_envs', data.get('num_envs', DEFAULT_NUM_ENVS), 1),
                     cpus_per_trial=_integer('resources.cpus_per_trial',
                                             data.get('cpus_per_trial', DEFAULT_CPUS_PER_TRIAL), 1))


def parse_study(data: Any, source: Path, out: Optional[Path] = None) -> Study:
    """The typed study of a parsed YAML document (``out`` overrides its ``out:``). StudyError on a mistake."""
    if not isinstance(data, Mapping):
        raise StudyError(f'expected a mapping of study keys, got {type(data).__name__}')
    check_keys('study', data, TOP_KEYS)
    for required in ('name', 'steps', 'seeds', 'variants'):
        if required not in data:
            raise StudyError(f'study: missing key {required!r}')
    name = _name('name', data['name'])
    steps = _integer('steps', data['steps'], 1)
    budget = _integer('budget', data.get('budget', steps), 1)
    if budget > steps:
        raise StudyError(f'budget: {budget} is beyond steps ({steps}), the schedule\'s end')
    snapshot_every = _integer('snapshot_every', data.get('snapshot_every', 0), 0)
    seeds = data['seeds']
    if not isinstance(seeds, list) or not seeds:
        raise StudyError(f'seeds: expected a list of integers, got {seeds!r}')
    seeds = tuple(_integer(f'seeds[{i}]', s, 0) for i, s in enumerate(seeds))
    if len(set(seeds)) != len(seeds):
        raise StudyError(f'seeds: {list(seeds)} repeats a seed')
    default_algo = data.get('algo', 'coto-ppo')
    if default_algo not in ALGORITHMS:
        raise StudyError(f'algo: {default_algo!r} is not one of {", ".join(ALGORITHMS)}')
    raw_variants = _mapping('variants', data['variants'])
    if not raw_variants:
        raise StudyError('variants: the study has none')
    variants = {_name(f'variants.{key}', key): parse_variant(key, value, default_algo, steps)
                for key, value in raw_variants.items()}
    out_dir = Path(out) if out is not None else Path(data.get('out', Path('runs') / name))
    cache = data.get('cache_dir')
    return Study(name=name, source=Path(source), out=out_dir, steps=steps, budget=budget,
                 snapshot_every=snapshot_every, seeds=seeds, evaluation=parse_evaluation(data.get('evaluation')),
                 references=parse_references(data.get('references'), variants),
                 resources=parse_resources(data.get('resources')), variants=variants,
                 cache_dir=Path(cache) if cache is not None else None)


def load_study(path: str | Path, out: Optional[Path] = None) -> Study:
    """Read and validate a study YAML file; StudyError (one line, naming the file) on any mistake."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise StudyError(f'{path}: cannot read the study file ({error.strerror})') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise StudyError(f'{path}: not valid YAML ({" ".join(str(error).split())})') from None
    try:
        return parse_study(data, path, out)
    except StudyError as error:
        raise StudyError(f'{path}: {error}') from None


__all__ = ['ALGORITHMS', 'Evaluation', 'References', 'Resources', 'Study', 'StudyError', 'Variant',
           'closest_key', 'default_planner', 'load_study', 'parse_study']
