"""coto_bag: rosbag2-format MCAP recording, replay and reports for the coto graph.

The modules without ``_node`` in their name are the pure core (no rclpy): :mod:`coto_bag.rosbag2_mcap`
(writer and reader), :mod:`coto_bag.message_definitions`, :mod:`coto_bag.qos_profiles`,
:mod:`coto_bag.recording` and :mod:`coto_bag.playback` (configuration and the logic of the two nodes), and
:mod:`coto_bag.report` and :mod:`coto_bag.training_audit` (their command-line tail in :mod:`coto_bag.command_line`).
"""
__version__ = '0.1.0'
