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
# What the arbitration compared: the learner options of coto_learner.config need it (a TO-baselined advantage, BC
# only where the TO won clearly, every step's proposal as a PPO sample). Empty arrays and NaN: not known (the
# candidate was missing or not simulated, or a transition from a recording made before these fields existed).
float64[] to_action             # the TO's candidate [v, delta]
float64 to_reward               # its simulated one-step reward
float64[] to_next_observation   # its simulated next observation (7 raw numbers)
float64[] rl_action             # the policy's candidate [v, delta]
float64 rl_reward               # its simulated one-step reward
float64[] rl_next_observation   # its simulated next observation
float64 rl_log_prob             # log-prob of rl_action under the policy that proposed it (policy_version)
float64 rl_value                # critic's value of observation under that policy
