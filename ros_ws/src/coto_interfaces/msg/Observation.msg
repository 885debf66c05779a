# The paper's 7-number observation, named. The learner's services take the same numbers, in this order,
# as a plain float64[] so that the learner stays environment-agnostic.

std_msgs/Header header
uint32 episode
uint32 step             # control step within the episode (0 at reset)
float64 distance_to_goal  # [m]
float64 heading_error     # bearing to the goal minus yaw [rad], wrapped to [-pi, pi]
float64 steering_angle    # [rad]
float64 vx                # [m/s], odom frame
float64 vy                # [m/s], odom frame
float64 yaw_rate          # [rad/s]
float64 steering_rate     # [rad/s]
