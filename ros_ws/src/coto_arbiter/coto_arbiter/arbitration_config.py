"""How the executed action is chosen each control step: one typed configuration for every place that arbitrates.

The in-process controller and trainer (``coto_arbiter.in_process``, ``coto_arbiter.coto_env``), the arbiter node's
parameters (``coto_arbiter.arbiter_node``), the ``coto`` flags (``coto evaluate``, ``coto train``, ``coto render``)
and a study's variants (``coto_cli.study_spec``) are all built from :class:`ArbitrationConfig`, once, at the top;
its fields say what each setting means, in which unit and range::

    config = load_dataclass(ArbitrationConfig, {'mode': 'coto', 'comparison': 'horizon'})
    rule = config.rule()          # the comparison, a strategy (coto_arbiter.comparisons)

One vocabulary for who drives: ``coto`` (Algorithm 1: both candidates simulated, the better one executed), ``to``
(the trajectory optimizer alone) and ``policy`` (the policy alone). The names used before are still taken:
``to-only`` for ``to``, ``policy-only`` and ``ppo`` for ``policy``.
"""
from __future__ import annotations

from dataclasses import dataclass

from coto_config.options import check_options, option

from coto_arbiter.arbitration import MAX_TIE_BAND_M, Mode

#: Old names of the modes, still taken everywhere a mode is.
MODE_ALIASES = {'to-only': 'to', 'policy-only': 'policy', 'ppo': 'policy'}
#: The comparisons (coto_arbiter.comparisons), in order of cost.
COMPARISONS = ('one-step', 'lookahead', 'horizon')


@dataclass(frozen=True)
class ArbitrationConfig:
    """Who drives, and what the two simulated candidates are compared on."""

    mode: str = option('coto', "who drives: 'coto' (Algorithm 1: the policy's and the TO's candidates simulated one "
                               "step ahead, the better one executed, ties to the TO), 'to' (the trajectory optimizer "
                               "alone) or 'policy' (the policy alone)",
                       choices=tuple(m.label for m in Mode), aliases=MODE_ALIASES)
    comparison: str = option(
        'one-step', "coto: what the candidates are compared on: 'one-step', the one-step reward (Algorithm 1 as "
                    "published); 'lookahead', plus the progress the TO's plan from each candidate's end state "
                    "promises over its horizon (one more solve per candidate); 'horizon', each candidate continued "
                    "by its own controller in the exact simulator for the TO's horizon, valued by the progress made "
                    "minus the way still to drive (the TO replanning every step, the policy's mode)",
        choices=COMPARISONS)
    rl_margin: float = option(
        0.0, 'coto: the policy wins only by a compared value larger than the TO\'s by this much (0: Algorithm 1); '
             'negative, down to -0.01: a tie band, the policy also wins when at most that much worse, which weakens '
             '"never worse than the TO" by up to that much per step', unit='m', low=-MAX_TIE_BAND_M, high=1.0)
    horizon_replan_steps: int = option(
        1, "horizon: the TO's continuation solves again every this many control steps, following its last plan's "
           "commands in between (1: every step, as the TO drives)", low=1, high=100)

    def __post_init__(self) -> None:
        check_options(self)

    @property
    def arbiter_mode(self) -> Mode:
        """The mode as the code and the decision records hold it."""
        return Mode.parse(self.mode)

    @property
    def arbitrates(self) -> bool:
        """Both candidates compete (mode coto); the comparison and the margin apply only then."""
        return self.arbiter_mode is Mode.COTO

    def rule(self):
        """The comparison strategy (:mod:`coto_arbiter.comparisons`)."""
        from coto_arbiter.comparisons import comparison_rule

        return comparison_rule(self.comparison, self)

    def as_dict(self) -> dict:
        return {'mode': self.mode, 'comparison': self.comparison, 'rl_margin': self.rl_margin,
                'horizon_replan_steps': self.horizon_replan_steps}
