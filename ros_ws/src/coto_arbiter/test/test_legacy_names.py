"""Files and recorded messages that call the policy share rl_share or ppo_action_share read as policy_share."""
import math
from types import SimpleNamespace

from coto_arbiter.legacy_names import message_policy_share, with_policy_share


def test_an_old_name_is_renamed_in_its_place_and_a_current_record_is_left_as_it_is():
    old = {'seed': 1, 'rl_share': 0.25, 'steps': 200}
    assert list(with_policy_share(old).items()) == [('seed', 1), ('policy_share', 0.25), ('steps', 200)]
    assert with_policy_share({'mode': 'coto', 'ppo_action_share': 0.5}) == {'mode': 'coto', 'policy_share': 0.5}
    current = {'policy_share': 0.75, 'rl_share': 0.1}   # the current name wins; nothing is overwritten
    assert with_policy_share(current) == current


def test_an_episode_summary_of_either_message_definition_gives_its_share():
    assert message_policy_share(SimpleNamespace(policy_share=0.4)) == 0.4
    assert message_policy_share(SimpleNamespace(rl_share=0.3)) == 0.3   # decoded with an older recorded schema
    assert math.isnan(message_policy_share(SimpleNamespace(episode=1)))
