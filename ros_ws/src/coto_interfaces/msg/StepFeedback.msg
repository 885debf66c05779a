# What one executed control step gave: published by the sim after every real step.

std_msgs/Header header
uint32 episode
uint32 step                # control step index after this step (1..episode length)
float64 reward             # gamma_s * Phi(s') - Phi(s), computed against the goal before any re-draw
float64 episode_return     # sum of rewards since reset
uint32 goals_reached       # flags reached since reset
bool goal_reached          # the flag was reached (and re-drawn) on this step
bool terminated
bool truncated
CarCommand command         # the command that was executed
