"""Older names, translated on read in this one place: the policy's share of executed actions, and the modes.

The share of executed actions that were the policy's is ``policy_share`` everywhere coto writes it: the
EpisodeSummary and LearnerStatus messages, an evaluation's episodes.csv column and summary, progress.csv,
the bag report, the never-worse and Table 1 outputs. Files written by earlier versions of coto call it
``rl_share`` (EpisodeSummary in recorded MCAPs, episodes.csv, the per-episode records of an evaluation cache
file) or ``ppo_action_share`` (an evaluation's summary). The results committed under ``results/`` keep
those names - they are the files that were measured - and their readers (:mod:`coto_cli.eval_cache`,
:mod:`coto_bag.report`) go through the functions below, so they load old and new files alike.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

POLICY_SHARE = 'policy_share'
#: Earlier names of ``policy_share``, in files and recorded messages written before it had one name.
OLD_POLICY_SHARE_NAMES = ('rl_share', 'ppo_action_share')


def with_policy_share(record: Mapping[str, Any]) -> dict[str, Any]:
    """``record`` with an old name of the policy share renamed to ``policy_share`` (its place kept)."""
    if POLICY_SHARE in record:
        return dict(record)
    return {POLICY_SHARE if key in OLD_POLICY_SHARE_NAMES else key: value for key, value in record.items()}


def message_policy_share(msg: Any) -> float:
    """An EpisodeSummary's policy share: ``policy_share``, or ``rl_share`` in a message decoded from an MCAP
    recorded with the older message definition (the MCAP carries its own schema); NaN if it has neither."""
    for name in (POLICY_SHARE, *OLD_POLICY_SHARE_NAMES):
        if hasattr(msg, name):
            return float(getattr(msg, name))
    return math.nan


#: What an evaluation cache file of a mode was called before the modes had one vocabulary
#: (``coto_arbiter.arbitration_config``): the policy alone was ``ppo`` or ``policy-only``.
OLD_MODE_LABELS = {'policy': ('ppo', 'policy-only')}


def old_cache_labels(label: str) -> list[str]:
    """Older spellings of an evaluation cache label ``<mode>-<det|sto>`` (``policy-det`` -> ``ppo-det``, ...)."""
    mode, _, rest = label.partition('-')
    return [f'{old}-{rest}' for old in OLD_MODE_LABELS.get(mode, ())] if rest else []
