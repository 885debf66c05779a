"""``coto training-audit LOG.mcap``: did the learner of a graph training run learn from every transition, and
was every policy version it published served? (no rclpy needed)

A recording of ``scripts/launch_graph.sh --train`` holds every group's ``Decision`` stream, every
``Transition`` the arbiters sent and the learner's ``LearnerStatus``. From those alone this checks:

* **transitions**: per stream, one transition per executed step of the arbiter's decisions (each executed
  RL or TO step of a group has exactly one, same episode and step), and within a stream consecutive steps of
  each episode in order: none lost, duplicated or reordered on the way to the recorder;
* **learned from**: the learner's final count of transitions received equals them (with ``--learner-dir``, its
  ``status.json``, written as it stopped, or else the later of its last checkpoint's count and its last
  ``learner_status`` in the log, which may be up to a status period older than the end);
* **degraded steps** (counted, not checked): decisions without the policy's candidate (the learner did not
  answer in time: the TO alone drove, and the step is learned from as a TO-won one) or without a plan;
* **versions**: the versions the decisions' policy candidates came from run 0, 1, ... without a gap up to the
  last version the learner published (the very last may come after the last decision), and no decision used
  a version the learner had not published.

With ``--learner-dir`` (the learner's ``out_dir``) it also reads ``progress.csv``: updates done, transitions
consumed by them, and the policy-won samples of an older version than the one each update started from
(``stale_ppo_samples``). The same count is estimated from the log alone (``stale_from_log``). The last printed line is one JSON object; the exit code is 0 when every check holds,
1 when one fails, 2 for a log that cannot be read.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any, Dict, List, Optional

from coto_bag.command_line import add_log_argument, log_heading, module_main, print_result
from coto_bag.rosbag2_mcap import Rosbag2McapReader

TRANSITION = 'coto_interfaces/msg/Transition'
DECISION = 'coto_interfaces/msg/Decision'
LEARNER_STATUS = 'coto_interfaces/msg/LearnerStatus'
#: CarCommand.SOURCE_RL / SOURCE_TO: the executed sources a learner learns from.
LEARNED_SOURCES = (1, 2)


def _stream_order(steps: List[tuple]) -> Dict[str, int]:
    """One stream's (episode, step) keys in arrival order: ``lost``, the steps missing below the last step
    seen of each episode (every episode starts at step 0); ``duplicated``, keys that came again;
    ``reordered``, keys that arrived after a later key of the stream."""
    seen: set = set()
    duplicated = reordered = 0
    latest: Optional[tuple] = None
    for key in steps:
        if key in seen:
            duplicated += 1
            continue
        seen.add(key)
        if latest is not None and key < latest:
            reordered += 1
        latest = key if latest is None else max(latest, key)
    last_step: Dict[int, int] = {}
    for episode, step in seen:
        last_step[episode] = max(step, last_step.get(episode, step))
    lost = sum(last + 1 for last in last_step.values()) - len(seen)
    return {'lost': lost, 'duplicated': duplicated, 'reordered': reordered}


def stale_draws(policy_draws: List[Optional[int]], update_every: int) -> Dict[str, int]:
    """Policy-won samples drawn by an older version than the one their update starts from, with the log's order
    as the learner's: the k-th block of ``update_every`` learnable transitions (k = 0, 1, ...) is the rollout of
    the update that starts from version k (exact while every update ends before its successor's block is full,
    which the learner's own ``stale_ppo_samples`` column does not need)."""
    stale = total = 0
    for k in range(len(policy_draws) // update_every):
        block = [v for v in policy_draws[k * update_every:(k + 1) * update_every] if v is not None]
        total += len(block)
        stale += sum(v < k for v in block)
    return {'stale': stale, 'policy_samples': total}


def audit(path, learner_dir=None, update_every: int = 2048) -> Dict[str, Any]:
    """The audit of a graph training log as a dict (see the module docstring). Raises FileNotFoundError or
    ValueError for a log that cannot be read."""
    reader = Rosbag2McapReader(path)
    wanted = {channel.topic: channel.schema_name for channel in reader.channels().values()
              if channel.schema_name in (TRANSITION, DECISION, LEARNER_STATUS)}
    transitions: Dict[str, List[tuple]] = defaultdict(list)          # (episode, step), in arrival order
    learnable_steps: Dict[str, set] = defaultdict(set)
    transition_sources: Dict[str, Counter] = defaultdict(Counter)
    policy_draws: List[Optional[int]] = []     # per learnable transition in log order: the drawing version (RL)
    executed: Dict[str, set] = defaultdict(set)
    decisions: Counter = Counter()
    without_policy: Counter = Counter()       # decisions the learner did not answer in time (TO alone)
    without_plan: Counter = Counter()
    versions_used: Counter = Counter()
    published: List[int] = []
    last_status = None
    for message, msg in reader.decoded_messages(topic_filter=lambda topic: topic in wanted):
        kind = wanted[message.channel.topic]
        if kind == TRANSITION:
            key = (int(msg.episode), int(msg.step))
            transitions[msg.stream_id].append(key)
            transition_sources[msg.stream_id][int(msg.source)] += 1
            if int(msg.source) in LEARNED_SOURCES:
                learnable_steps[msg.stream_id].add(key)
                policy_draws.append(int(msg.policy_version) if int(msg.source) == 1 else None)
        elif kind == DECISION:
            decisions[msg.stream_id] += 1
            without_policy[msg.stream_id] += not msg.rl_available
            without_plan[msg.stream_id] += not msg.to_available
            if int(msg.executed.source) in LEARNED_SOURCES:
                executed[msg.stream_id].add((int(msg.episode), int(msg.step)))
            if msg.rl_available:
                versions_used[int(msg.policy_version)] += 1
        else:
            published.append(int(msg.policy_version))
            last_status = msg
    if not decisions or not transitions:
        raise ValueError(f'{path}: no Decision and Transition messages: not a recording of a graph training run')

    streams = {}
    for stream in sorted(set(transitions) | set(decisions)):
        got = transitions.get(stream, [])
        order = _stream_order(got)
        missing = len(executed.get(stream, set()) - learnable_steps.get(stream, set()))
        extra = len(learnable_steps.get(stream, set()) - executed.get(stream, set()))
        streams[stream] = {'decisions': decisions.get(stream, 0), 'executed_rl_or_to': len(executed.get(stream, ())),
                           'decisions_without_policy': without_policy.get(stream, 0),
                           'decisions_without_plan': without_plan.get(stream, 0),
                           'transitions': len(got),
                           'transitions_rl': transition_sources[stream].get(1, 0),
                           'transitions_to': transition_sources[stream].get(2, 0),
                           'executed_without_transition': missing, 'transition_without_decision': extra, **order}
    learnable = sum(transition_sources[s].get(source, 0) for s in transition_sources for source in LEARNED_SOURCES)
    learner = None if last_status is None else {
        'transitions_received': int(last_status.transitions_received), 'updates': int(last_status.updates),
        'policy_version': int(last_status.policy_version), 'from': 'the last learner_status in the log'}
    final_status = Path(learner_dir) / 'status.json' if learner_dir is not None else None
    checkpoint = Path(learner_dir) / 'checkpoint.pt' if learner_dir is not None else None
    if final_status is not None and final_status.is_file():
        # Written as the learner stopped: the log's last status may be up to a status period older.
        final = json.loads(final_status.read_text())
        learner = {key: int(final[key]) for key in ('transitions_received', 'updates', 'policy_version')}
        learner['from'] = str(final_status)
    elif checkpoint is not None and checkpoint.is_file():
        # A learner without status.json (stopped before it wrote one, or older): its last checkpoint's count is
        # also a count of transitions it received; the larger of the two is the later.
        from coto_learner.checkpoint import read_archive
        data = read_archive(checkpoint, kinds=('checkpoint',))
        received = int(data.get('trainer', {}).get('transitions_received', 0))
        if learner is None or received > learner['transitions_received']:
            learner = {'transitions_received': received, 'updates': int(data['algorithm']['ppo_updates']),
                       'policy_version': int(data['policy_version']), 'from': f'{checkpoint} (its last update)'}
    if learner is not None:
        published.append(learner['policy_version'])
    final_version = max(published) if published else 0
    used = sorted(versions_used)
    gaps = [v for v in range(0, max(used) + 1) if v not in versions_used] if used else []
    unpublished = [v for v in used if v > final_version]
    result: Dict[str, Any] = {
        'log': str(reader.path), 'finalized': reader.finalized,
        'streams': streams,
        'transitions': sum(len(v) for v in transitions.values()), 'transitions_learnable': learnable,
        'learner': learner,
        'versions': {'published_last': final_version, 'served_first': used[0] if used else None,
                     'served_last': used[-1] if used else None, 'served_count': len(used),
                     'not_served': gaps, 'served_but_not_published': unpublished,
                     'decisions_per_version_min': min(versions_used.values()) if used else 0},
        'stale_from_log': stale_draws(policy_draws, update_every),
    }
    checks = {
        'every executed step has its transition': all(s['executed_without_transition'] == 0
                                                      and s['transition_without_decision'] == 0
                                                      for s in streams.values()),
        'no transition lost, duplicated or reordered': all(s['lost'] == s['duplicated'] == s['reordered'] == 0
                                                           for s in streams.values()),
        'the learner received every transition': learner is not None
        and learner['transitions_received'] == learnable,
        'every published version was served (the last may come after the last decision)':
            bool(used) and not gaps and not unpublished and used[-1] >= final_version - 1,
    }
    if learner_dir is not None:
        progress = Path(learner_dir) / 'progress.csv'
        if not progress.is_file():
            raise FileNotFoundError(f'{progress}: no progress.csv (--learner-dir is the learner\'s out_dir)')
        with progress.open(newline='') as f:
            rows = list(csv.DictReader(f))
        consumed = int(float(rows[-1]['env_steps'])) if rows else 0
        result['progress'] = {'updates': len(rows), 'transitions_consumed': consumed,
                              'stale_ppo_samples': sum(int(float(r.get('stale_ppo_samples') or 0)) for r in rows),
                              'ppo_samples': sum(int(float(r['ppo_samples'])) for r in rows)}
        checks['the updates consumed only transitions the log holds'] = consumed <= learnable
        checks['one policy version per update'] = len(rows) == final_version
    result['checks'] = checks
    result['ok'] = all(checks.values())
    return result


def summary_lines(result: Dict[str, Any]) -> List[str]:
    lines = [log_heading(result)]
    for stream, s in result['streams'].items():
        lines.append(f"stream {stream}: {s['decisions']} decisions, {s['transitions']} transitions "
                     f"({s['transitions_rl']} policy, {s['transitions_to']} TO); lost {s['lost']}, duplicated "
                     f"{s['duplicated']}, reordered {s['reordered']}; executed without transition "
                     f"{s['executed_without_transition']}; {s['decisions_without_policy']} decisions without the "
                     f"policy's candidate, {s['decisions_without_plan']} without a plan")
    learner = result['learner']
    if learner is not None:
        lines.append(f"learner: {learner['transitions_received']} of {result['transitions_learnable']} learnable "
                     f"transitions received, {learner['updates']} updates, version {learner['policy_version']} "
                     f"({learner['from']})")
    v = result['versions']
    lines.append(f"versions served by decisions: {v['served_first']}..{v['served_last']} ({v['served_count']}, at "
                 f"least {v['decisions_per_version_min']} decisions each); not served {v['not_served'] or 'none'}")
    st = result['stale_from_log']
    lines.append(f"from the log's order: {st['stale']} of {st['policy_samples']} policy samples of full rollouts "
                 "drawn by an older version than their update's")
    if 'progress' in result:
        p = result['progress']
        lines.append(f"progress.csv: {p['updates']} updates consumed {p['transitions_consumed']} transitions; "
                     f"{p['stale_ppo_samples']} of {p['ppo_samples']} policy samples from an older version")
    for name, ok in result['checks'].items():
        lines.append(f"  {'ok  ' if ok else 'FAIL'} {name}")
    return lines


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_argument(parser, 'the recording of a graph training run')
    parser.add_argument('--learner-dir', default=None,
                        help="the learner's out_dir: also check its progress.csv against the log")
    parser.add_argument('--update-every', type=int, default=2048,
                        help="the learner's update_every (transitions per update; default 2048)")


def run(args: argparse.Namespace) -> int:
    """Print the audit; the last line is one JSON object. 0 = every check ok, 1 = one failed, 2 = bad input."""
    def checked_audit() -> Dict[str, Any]:
        if args.update_every < 1:
            raise ValueError(f'--update-every must be >= 1, got {args.update_every}')
        return audit(args.log, args.learner_dir, args.update_every)
    return print_result('training-audit', checked_audit, summary_lines, lambda result: result['ok'])


def main(argv: Optional[List[str]] = None) -> int:
    return module_main('python -m coto_bag.training_audit', __doc__, add_arguments, run, argv)


if __name__ == '__main__':
    sys.exit(main())
