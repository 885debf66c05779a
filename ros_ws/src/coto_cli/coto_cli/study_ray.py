"""Ray for `coto study`: the local Ray it starts (loopback only), what a killed earlier run of it left, the trials
trained as one Ray Tune experiment with a progress bar each, and the missing evaluations as Ray tasks.

Ray stays on this machine unless an address is given: its processes bind to 127.0.0.1, usage statistics and the
dashboard are off, Ray's token authentication of its own processes is on. A cluster on this machine's loopback
is joined on loopback. A local session is recorded in ``<out>/study/ray-session.json``; a driver killed with
SIGKILL leaves that session's agents behind, and the next run of the study ends them (by pid, identified by their
session and by being orphaned) before it starts its own. What the study does with Ray: :mod:`coto_cli.study`.
"""
from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path
from typing import Optional

from coto_cli.study_spec import Study

#: Ray's settings for an embedded, local-only Ray (set before ray is imported).
LOCAL_RAY_ENV = {
    'RAY_USAGE_STATS_ENABLED': '0',             # no usage statistics sent anywhere
    'RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER': '0',   # "no cluster": Ray takes 127.0.0.1 as this node's address
    'RAY_AIR_NEW_OUTPUT': '0',                  # Tune's console tables off (verbose=0): our progress bars
    'RAY_DEDUP_LOGS': '0',
}
CLUSTER_RAY_ENV = {key: LOCAL_RAY_ENV[key]
                   for key in ('RAY_USAGE_STATS_ENABLED', 'RAY_AIR_NEW_OUTPUT', 'RAY_DEDUP_LOGS')}



def uses_session(pid: int, session_dir: str) -> bool:
    """Whether process ``pid`` belongs to the Ray session in ``session_dir``: named in its command line, or holding
    a file of it open (Ray's agents rename themselves ray::DashboardAgent, but keep their session's logs open)."""
    try:
        if session_dir in Path(f'/proc/{pid}/cmdline').read_bytes().decode(errors='replace'):
            return True
        for fd in os.listdir(f'/proc/{pid}/fd'):
            try:
                if os.readlink(f'/proc/{pid}/fd/{fd}').startswith(session_dir):
                    return True
            except OSError:
                continue
    except OSError:
        return False
    return False


def orphans_of_session(session_dir: str) -> list[int]:
    """Processes of a finished local Ray session left behind, their parent gone: a SIGKILLed driver's Ray agents
    outlive it. Identified by their session (:func:`uses_session`) and by being orphaned (parent pid 1)."""
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            ppid = int((entry / 'stat').read_text().rsplit(')', 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == 1 and uses_session(int(entry.name), session_dir):
            found.append(int(entry.name))
    return found


def end_leftovers(study: Study) -> None:
    """End the processes a killed earlier run of this study left (by pid, after SIGTERM, SIGKILL)."""
    record = study.state_dir / 'ray-session.json'
    try:
        session_dir = json.loads(record.read_text())['session_dir']
    except (OSError, ValueError, KeyError):
        return
    pids = orphans_of_session(session_dir)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and any(Path(f'/proc/{p}').exists() for p in pids):
            time.sleep(0.1)
        pids = [p for p in pids if Path(f'/proc/{p}').exists()]
        if not pids:
            break


def is_loopback_address(address: str) -> bool:
    host = address.rsplit(':', 1)[0].strip('[]') if ':' in address else address
    return host in ('localhost', '::1') or host.startswith('127.')


def start_ray(study: Study, address: Optional[str], num_cpus: Optional[int]) -> None:
    # A cluster on this machine's loopback (ray start --node-ip-address 127.0.0.1) is joined on loopback too:
    # otherwise Ray would turn 127.0.0.1 into the machine's outward address, where that cluster does not listen.
    os.environ.update(LOCAL_RAY_ENV if not address or is_loopback_address(address) else CLUSTER_RAY_ENV)
    import logging

    import ray

    # Tune's own advice on an interrupted run (Tuner.restore ...) is not how a study resumes: this command says
    # what to do. Trial errors still reach the user through the results.
    logging.getLogger('ray.tune').setLevel(logging.ERROR)
    # Ray's token authentication of its own processes stays on; its notice that it is on is not news.
    logging.getLogger('ray._private.authentication.authentication_token_setup').setLevel(logging.ERROR)

    if address:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
        return
    end_leftovers(study)
    # address='local': always a new Ray of our own, never one that something else started on this machine.
    context = ray.init(address='local', num_cpus=num_cpus or os.cpu_count(), include_dashboard=False,
                       _node_ip_address='127.0.0.1',
                       log_to_driver=False, logging_level=logging.WARNING)
    from coto_cli.study_eval import write_json
    write_json(study.state_dir / 'ray-session.json', {'session_dir': context.address_info['session_dir'],
                                                      'driver_pid': os.getpid(),
                                                      'gcs_address': context.address_info['gcs_address']})


def progress_callback(statuses: list, enabled: bool):
    """A Ray Tune callback that draws a progress bar per trial from its reported updates (tqdm)."""
    from ray import tune
    from tqdm.auto import tqdm

    class TrialProgress(tune.Callback):
        def __init__(self) -> None:
            self.bars = {s.trial.name: tqdm(total=s.trial.budget, initial=s.env_steps, desc=f'{s.trial.name:<28}',
                                            unit='step', position=i, leave=True, disable=not enabled,
                                            dynamic_ncols=True, smoothing=0.1)
                         for i, s in enumerate(statuses)}

        def on_trial_result(self, iteration, trials, trial, result, **info) -> None:
            bar = self.bars.get(result.get('trial'))
            if bar is None:
                return
            bar.update(max(0, int(result.get('env_steps', 0)) - bar.n))
            postfix = {}
            if not math.isnan(result.get('ep_reward_mean_100', math.nan)):
                postfix['rew100'] = f"{result['ep_reward_mean_100']:.2f}"
            if not math.isnan(result.get('policy_share', math.nan)):
                postfix['policy'] = f"{result['policy_share']:.0%}"
            if 'evaluations' in result:
                postfix['evaluated'] = f"{result['evaluated']}/{result['evaluations']}"
            bar.set_postfix(postfix, refresh=True)

        def on_trial_error(self, iteration, trials, trial, **info) -> None:
            name = f"{trial.config['trial']['variant']}-s{trial.config['trial']['seed']}"
            if name in self.bars:
                self.bars[name].set_description(f'{name:<22} ERROR')

        def close(self) -> None:
            for bar in self.bars.values():
                bar.close()

    return TrialProgress()


def train_pending(study: Study, pending: list, evaluations: dict[str, dict], progress: bool) -> list[str]:
    """Train the unfinished trials as one Ray Tune experiment, each evaluating its own policies once trained as
    ``evaluations`` says (:func:`coto_cli.study.trial_evaluations`); one-line errors of the failed ones."""
    from ray import tune

    from coto_cli.study_trials import train_trial

    callback = progress_callback(pending, progress)
    tuner = tune.Tuner(
        tune.with_resources(train_trial, {'cpu': study.resources.cpus_per_trial}),
        param_space={'trial': tune.grid_search([{**s.trial.to_dict(), 'evaluation': evaluations[s.trial.name]}
                                                for s in pending]),
                     'lock_dir': str((study.state_dir / 'locks').resolve())},
        tune_config=tune.TuneConfig(
            # A finished trial's worker process (its imports, its planner build) takes the next trial.
            reuse_actors=True,
            trial_name_creator=lambda t: f"{t.config['trial']['variant']}-s{t.config['trial']['seed']}",
            trial_dirname_creator=lambda t: f"{t.config['trial']['variant']}-s{t.config['trial']['seed']}"),
        run_config=tune.RunConfig(name=time.strftime('%Y%m%d-%H%M%S'),
                                  storage_path=str((study.state_dir / 'tune').resolve()),
                                  verbose=0, callbacks=[callback],
                                  # A trial that dies (its worker lost, say) is started once more: it resumes from
                                  # its run directory's checkpoint.pt, the only checkpoint a trial has.
                                  failure_config=tune.FailureConfig(max_failures=1)))
    try:
        grid = tuner.fit()
    finally:
        callback.close()
    errors = []
    for result in grid:
        if result.error is not None:
            name = result.config['trial']['variant'] + '-s' + str(result.config['trial']['seed'])
            errors.append(f'{name}: {_one_line(result.error)}')
    return errors


def _one_line(error: BaseException) -> str:
    cause = getattr(error, 'cause', None) or error
    text = str(cause).strip().splitlines()
    # Ray wraps the trial's exception in a traceback; its last line is the exception itself.
    return text[-1] if text else type(cause).__name__



def evaluate_all(jobs: list, cache_dir: Path, progress: bool) -> dict:
    """Every evaluation's summary: cached ones read here, the rest as Ray tasks of one CPU each."""
    from coto_cli.study_eval import evaluate_job, run_evaluations

    def submit(job):
        import ray
        remote = ray.remote(num_cpus=1, max_retries=1)(evaluate_job)
        return remote.remote(str(cache_dir), job)

    def wait(refs):
        import ray
        return ray.wait(refs, num_returns=1)

    def fetch(ref):
        import ray
        return ray.get(ref)

    return run_evaluations(jobs, cache_dir, submit=submit, wait=wait, fetch=fetch, progress=progress)

