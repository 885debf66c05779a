# Full planar state of the car: the base link centre of mass in the odom frame (REP 105).
# Velocities are expressed in the world (odom) frame, as the paper's observation uses them.

std_msgs/Header header
float64 x               # [m]
float64 y               # [m]
float64 yaw             # [rad], wrapped to [-pi, pi]
float64 steering_angle  # [rad]
float64 vx              # [m/s], odom frame
float64 vy              # [m/s], odom frame
float64 yaw_rate        # [rad/s]
float64 steering_rate   # [rad/s]
