# One executed control step, as the learner needs it (Algorithm 1: policy-chosen steps go to D_PPO,
# TO-chosen steps to D_SL). Observations are the raw (unnormalised) 7 numbers; actions are in physical units.

std_msgs/Header header
string stream_id           # which arbiter produced it; GAE runs per stream
uint32 episode
uint32 step
uint8 source               # CarCommand.SOURCE_RL or CarCommand.SOURCE_TO (others are not learned from)
float64[] observation
float64[] action
float64 reward
float64[] next_observation
bool terminated
bool truncated
float64 log_prob           # of action under the policy that sampled it (RL steps)
float64 value              # critic's value of observation under that policy (RL steps)
uint32 policy_version      # version of the policy that produced log_prob and value
