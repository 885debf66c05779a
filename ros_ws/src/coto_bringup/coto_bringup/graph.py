"""Turn a graph YAML into the `ros2 run` command lines that start it (used by scripts/launch_graph.sh).

ROS 2 from wheels has no `launch`; this keeps what a launch file would hold in one small, testable place and
lets a plain shell script start, watch and stop the processes. The YAML is a ROS 2 parameter file per node
type plus one `graph:` section::

    graph:
      groups: 1           # K namespaced groups /g0 .. /g{K-1}, each sim + planner + arbiter
      lock_step: true     # arbiters drive their sims through step services; false: 20 Hz real time
      episodes: 3         # lock-step: each arbiter runs this many episodes, then the graph stops
      first_seed: 0       # group g's episode i uses seed first_seed + 100000 g + i
      policy_file: results/coto-ppo/policy.pt
      planner_preset: paper   # coto_planner/presets/NAME.yaml under the planner block (the planner and the
                              # continuation node get both); null: the planner block alone
      train: false        # the learner collects transitions and updates the policy online
      record: true        # start the recorder (every topic to MCAP)
      live_view: false    # serve every topic to Foxglove (ws://127.0.0.1:8765; coto_bag live_view)
      live_view_port: null  # its TCP port (null: the live_view node's own, 8765); setting it turns it on
    sim:      {ros__parameters: {...}}
    planner:  {ros__parameters: {...}}
    continuation: {ros__parameters: {...}}   # its own; it also gets the planner's and the sim's env.* settings
    learner:  {ros__parameters: {...}}
    arbiter:  {ros__parameters: {...}}
    recorder: {ros__parameters: {...}}
    live_view: {ros__parameters: {...}}

Each group whose arbiter compares with the horizon comparison (``comparison: horizon``) gets a ``continuation``
node in its namespace (``coto_arbiter.continuation_node``): a world of its own with the group's planner settings,
the sim's environment settings and the learner's policy file, so its continuations are the in-process ones.

One learner in the root namespace serves every group: each arbiter's `act` and `transition` are remapped to
`/act` and `/transition`. In lock-step each group's sim is its clock: ``/clock`` with one group (the recorder
and learner on ``use_sim_time``), ``/g<i>/clock`` per group with several (each group's nodes on it, the recorder
and learner, shared, on the wall clock); see :func:`plan`. Run ``python -m coto_bringup.graph CONFIG [--groups K] ...
--params-dir DIR`` to print one process per line: ``<name>\\t<command>``.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Optional

import yaml

from coto_ros.processes import ros2_run_command

NODE_TYPES = ('recorder', 'live_view', 'learner', 'sim', 'planner', 'continuation', 'arbiter')
EXECUTABLES = {
    'sim': ('coto_sim', 'sim'),
    'planner': ('coto_planner', 'planner'),
    'learner': ('coto_learner', 'learner'),
    'arbiter': ('coto_arbiter', 'arbiter'),
    'continuation': ('coto_arbiter', 'continuation'),
    'recorder': ('coto_bag', 'recorder'),
    'live_view': ('coto_bag', 'live_view'),
}
SEEDS_PER_GROUP = 100_000
CLOCK_TOPIC = '/clock'
#: The recorder's node name (coto_bag recorder, in the root namespace): lock-step arbiters wait for its ~/ready.
RECORDER_NODE = '/recorder'


def group_clock_topic(group: int) -> str:
    """Where group ``group``'s lock-step sim publishes its clock when the graph has several groups."""
    return f'/g{group}/clock'


@dataclass
class GraphConfig:
    groups: int = 1
    lock_step: bool = True
    episodes: int = 3
    first_seed: int = 0
    policy_file: str = ''
    planner_preset: Optional[str] = None
    train: bool = False
    record: bool = True
    record_dir: str = 'runs/graph'
    live_view: bool = False
    live_view_port: Optional[int] = None

    def validate(self) -> None:
        if self.groups < 1:
            raise ValueError(f'graph.groups must be >= 1, got {self.groups}')
        if self.episodes < 0:
            raise ValueError(f'graph.episodes must be >= 0, got {self.episodes}')
        if self.planner_preset is not None:
            from coto_planner.evaluation import preset_names
            if self.planner_preset not in preset_names():
                raise ValueError(f'graph.planner_preset must be one of {", ".join(preset_names())}, got '
                                 f'{self.planner_preset!r}')
        if self.live_view_port is not None and not 1 <= self.live_view_port <= 65535:
            raise ValueError(f'graph.live_view_port must be in [1, 65535], got {self.live_view_port}')


@dataclass
class Process:
    name: str                      # unique, e.g. "g0/sim"
    package: str
    executable: str
    namespace: str = '/'
    params_file: Optional[Path] = None
    parameters: dict[str, Any] = field(default_factory=dict)
    remaps: dict[str, str] = field(default_factory=dict)

    def command(self) -> list[str]:
        return ros2_run_command(self.package, self.executable, namespace=self.namespace, remaps=self.remaps,
                                params_file=self.params_file, parameters=self.parameters)


def load(path: Path, overrides: Optional[dict[str, Any]] = None) -> tuple[GraphConfig, dict[str, dict]]:
    """The graph section and each node type's ros__parameters from ``path``, with ``overrides`` applied."""
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except FileNotFoundError:
        raise ValueError(f'graph config not found: {path}') from None
    except yaml.YAMLError as error:
        raise ValueError(f'graph config {path} is not valid YAML: {error}') from None
    if not isinstance(data, dict):
        raise ValueError(f'graph config {path} must be a mapping')
    unknown = set(data) - set(NODE_TYPES) - {'graph'}
    if unknown:
        raise ValueError(f'graph config {path}: unknown sections {sorted(unknown)}; '
                         f"expected 'graph' and node types {list(NODE_TYPES)}")
    graph_data = dict(data.get('graph') or {})
    names = {f.name for f in fields(GraphConfig)}
    bad = set(graph_data) - names
    if bad:
        raise ValueError(f'graph config {path}: unknown graph keys {sorted(bad)}; known: {sorted(names)}')
    graph_data.update({k: v for k, v in (overrides or {}).items() if v is not None})
    graph = GraphConfig(**graph_data)
    graph.validate()
    node_parameters = {}
    for node_type in NODE_TYPES:
        section = data.get(node_type) or {}
        node_parameters[node_type] = dict(section.get('ros__parameters') or {})
    return graph, node_parameters


def plan(graph: GraphConfig, node_parameters: dict[str, dict], params_dir: Path, repo_root: Path) -> list[Process]:
    """The processes of the graph, in start order; writes one ROS parameter file per node type."""
    params_dir.mkdir(parents=True, exist_ok=True)
    node_parameters = {**node_parameters, 'planner': planner_parameters(graph, node_parameters)}
    node_parameters['continuation'] = continuation_parameters(graph, node_parameters)
    params_files = {}
    for node_type, parameters in node_parameters.items():
        params_file = params_dir / f'{node_type}.yaml'
        # '/**' applies the file to the node in whatever namespace it runs.
        params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': parameters}}, sort_keys=False))
        params_files[node_type] = params_file

    def make(name: str, node_type: str, namespace: str = '/', **kw: Any) -> Process:
        package, executable = EXECUTABLES[node_type]
        return Process(name, package, executable, namespace, params_files[node_type], **kw)

    policy_file = ''
    if graph.policy_file:
        policy = Path(graph.policy_file)
        policy_file = str(policy if policy.is_absolute() else repo_root / policy)

    # Time bases in lock-step: each group's sim is its group's clock, and the group's sim, planner, continuation
    # and arbiter run on it (use_sim_time). With one group that clock is /clock, and the recorder logs in it and the learner
    # stamps its status with it too. With several groups each sim publishes on its own /g<i>/clock (the group's
    # nodes remap /clock there, rclpy's TimeSource included), so no node sees two interleaved clocks; the
    # recorder and the learner, shared by the groups, keep the wall clock (the log times are receive times;
    # every group message carries its group's sim time in its header).
    lock_step_sim_time = graph.lock_step
    shared_sim_time = graph.lock_step and graph.groups == 1

    processes: list[Process] = []
    if graph.record:
        record_dir = Path(graph.record_dir)
        record_dir = record_dir if record_dir.is_absolute() else repo_root / record_dir
        recorder_parameters: dict[str, Any] = {'output': str(record_dir / 'graph.mcap'),
                                               'counts_file': str(record_dir / 'counts.json')}
        if shared_sim_time:
            recorder_parameters['use_sim_time'] = True
        processes.append(make('recorder', 'recorder', parameters=recorder_parameters))
    if graph.live_view or graph.live_view_port is not None:
        port = {} if graph.live_view_port is None else {'port': graph.live_view_port}
        processes.append(make('live_view', 'live_view', parameters=port))
    # A lock-step step is a chain of service calls (plan and act, simulate, step): on the C++ EventsExecutor
    # each hop costs far less than on the SingleThreadedExecutor (docs/design.md, section 5, "Executors"), so a
    # lock-step graph's sim, planner and learner run on it unless its config names their executor. Real time
    # keeps each node's default, the executor its 20 Hz loop was soaked with.
    def executor(node_type: str) -> dict[str, Any]:
        chosen = graph.lock_step and 'executor' not in node_parameters.get(node_type, {})
        return {'executor': 'events'} if chosen else {}

    learner_parameters: dict[str, Any] = {'training': graph.train, **executor('learner')}
    if shared_sim_time:
        learner_parameters['use_sim_time'] = True        # its status and diagnostics in the group's time too
    if policy_file:
        learner_parameters['policy_file'] = policy_file
    processes.append(make('learner', 'learner', parameters=learner_parameters))
    for group in range(graph.groups):
        namespace = f'/g{group}'
        clock: dict[str, Any] = {'use_sim_time': True} if lock_step_sim_time else {}
        clock_remap = {CLOCK_TOPIC: group_clock_topic(group)} if lock_step_sim_time and graph.groups > 1 else {}
        processes.append(make(f'g{group}/sim', 'sim', namespace,
                              parameters={'real_time': not graph.lock_step, **clock, **executor('sim')},
                              remaps=dict(clock_remap)))
        processes.append(make(f'g{group}/planner', 'planner', namespace, parameters={**clock, **executor('planner')},
                              remaps=dict(clock_remap)))
        if uses_continuations(node_parameters):
            continuation = {'policy_file': policy_file} if policy_file else {}
            processes.append(make(f'g{group}/continuation', 'continuation', namespace,
                                  parameters={**continuation, **clock, **executor('continuation')},
                                  remaps=dict(clock_remap)))
        # A lock-step arbiter drives its group as fast as it can: it starts once the recorder records everything
        # (the handshake; nothing a group publishes goes by unrecorded, whichever discovery finishes last).
        handshake = {'recorder_node': RECORDER_NODE} if graph.record and graph.lock_step else {}
        processes.append(make(
            f'g{group}/arbiter', 'arbiter', namespace,
            parameters={'lock_step': graph.lock_step, 'episodes': graph.episodes if graph.lock_step else 0,
                        'first_seed': graph.first_seed + SEEDS_PER_GROUP * group, **handshake, **clock},
            remaps={'act': '/act', 'transition': '/transition', **clock_remap}))
    return processes


def planner_parameters(graph: GraphConfig, node_parameters: dict[str, dict]) -> dict[str, Any]:
    """The planner's parameters: the graph's planner preset, then its own block."""
    from coto_planner.evaluation import load_preset

    preset = load_preset(graph.planner_preset) if graph.planner_preset else {}
    return {**preset, **(node_parameters.get('planner') or {})}


def uses_continuations(node_parameters: dict[str, dict]) -> bool:
    """Whether the arbiters compare with the horizon comparison: the groups then need continuation nodes."""
    return (node_parameters.get('arbiter') or {}).get('comparison') == 'horizon'


def continuation_parameters(graph: GraphConfig, node_parameters: dict[str, dict]) -> dict[str, Any]:
    """The continuation node's parameters: its own section, the planner's PlannerConfig fields (its TO must be the
    planner node's) and the sim's environment (``env``: its world must be the sim's)."""
    from dataclasses import fields as dataclass_fields

    from coto_planner.config import PlannerConfig

    planner_fields = {spec.name for spec in dataclass_fields(PlannerConfig)}
    parameters = {key: value for key, value in (node_parameters.get('planner') or {}).items() if key in planner_fields}
    sim = node_parameters.get('sim') or {}
    env = dict(sim.get('env') or {})
    env.update({key[len('env.'):]: value for key, value in sim.items() if key.startswith('env.')})
    if env:
        parameters['env'] = env
    parameters.update(node_parameters.get('continuation') or {})
    return parameters


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(description='print the processes of a coto graph, one per line')
    parser.add_argument('config', type=Path)
    parser.add_argument('--params-dir', type=Path, required=True, help='where to write the parameter files')
    parser.add_argument('--repo-root', type=Path, default=Path.cwd())
    parser.add_argument('--groups', type=int)
    parser.add_argument('--episodes', type=int)
    parser.add_argument('--policy-file')
    parser.add_argument('--record-dir')
    parser.add_argument('--real-time', dest='lock_step', action='store_false', default=None)
    parser.add_argument('--lock-step', dest='lock_step', action='store_true', default=None)
    parser.add_argument('--train', action='store_true', default=None)
    parser.add_argument('--no-record', dest='record', action='store_false', default=None)
    parser.add_argument('--live-view', dest='live_view', action='store_true', default=None)
    parser.add_argument('--live-view-port', type=int)
    args = parser.parse_args(argv)
    overrides = {key: getattr(args, key) for key in ('groups', 'episodes', 'policy_file', 'record_dir',
                                                     'lock_step', 'train', 'record', 'live_view',
                                                     'live_view_port')}
    try:
        graph, node_parameters = load(args.config, overrides)
    except ValueError as error:
        print(f'graph: {error}', file=sys.stderr)
        return 2
    for process in plan(graph, node_parameters, args.params_dir, args.repo_root.resolve()):
        print(f'{process.name}\t{shlex.join(process.command())}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
