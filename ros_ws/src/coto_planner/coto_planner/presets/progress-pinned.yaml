# Planner preset `progress-pinned`: `progress` with the measured speed pinned, as the paper pins q0-dot:
# the plan starts from the car's signed forward speed and changes it by at most a_max*dt per stage
# (a_max = 7 m/s^2, a little above what the racecar's motors give, ~5-6 m/s^2). Commanding the plan's speed
# two stages ahead (0.1 s) asks the wheel-speed controller for the acceleration the plan assumes; stage 0
# commands a target barely above the current speed and the car accelerates far slower than planned
# (TO alone, 20 episodes: stage 0 14.34 m, stage 2 18.19 m, stage 4 17.94 m, stage 6 16.11 m).
# With speed pinned the TO no longer commands bang-bang +-3 m/s reversals, so the one-step comparison with
# a policy is decided by the manoeuvre, not by millimetres of an instant reversal.
stage_distance_weight: 1.0
max_acceleration_mps2: 7.0
velocity_command_stage: 2
