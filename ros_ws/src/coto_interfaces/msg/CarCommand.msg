# A command for the car: the action [v, delta] of CarFlagRun, in SI units (REP 103).
# header.stamp: when the command was decided; header.frame_id: base_link.

uint8 SOURCE_UNKNOWN=0
uint8 SOURCE_RL=1        # sampled from (or the mode of) the learned policy
uint8 SOURCE_TO=2        # the trajectory optimizer's action
uint8 SOURCE_FALLBACK=3  # a safe command issued because a part of the graph failed (e.g. brake)
uint8 SOURCE_EXTERNAL=4  # a person or another program (teleoperation, scripted drive)

std_msgs/Header header
float64 velocity        # desired body velocity [m/s], in [-3, 3]
float64 steering_angle  # desired front-wheel steering angle [rad], in [-0.7, 0.7], positive to the left
uint8 source
