# The arbiter's record of one control step (Algorithm 1 of the paper, horizon 1).

uint8 MODE_COTO=0         # both candidates simulated, the better one executed (ties go to TO)
uint8 MODE_TO_ONLY=1
uint8 MODE_POLICY_ONLY=2

std_msgs/Header header
string stream_id          # the arbiter's namespace; several arbiter groups may feed one learner
uint32 episode
uint32 step
uint8 mode
bool deterministic        # policy action was the mode of the Beta distribution

CarCommand to_command     # trajectory optimizer's candidate (source TO)
CarCommand rl_command     # policy's candidate (source RL)
bool to_available         # the planner answered in time (or its shifted previous plan was used)
bool rl_available         # the learner answered in time
float64 to_reward         # simulated one-step reward of each candidate (NaN when not simulated)
float64 rl_reward
float64 rl_margin         # [m] the policy won only by more than this (negative: a tie band; 0: the paper)

CarCommand executed       # the command that was published; executed.source tells who won
uint8 winner              # CarCommand.SOURCE_* of the executed command

# Planner
bool planner_success      # the solver converged on this step
bool planner_degraded     # the previous plan shifted by one step was used (failure or late answer)
float64 planner_solve_time   # [s]
float64 time_to_goal         # planner's estimate of the time to reach the goal [s] (inf if unknown)

# Policy
float64 rl_log_prob
float64 rl_value
uint32 policy_version

# Timing [s]
float64 planner_latency     # request -> response, as seen by the arbiter
float64 learner_latency
float64 simulate_latency
float64 decision_latency    # observation received -> command published

string degraded_reason      # empty when everything answered in time; otherwise what degraded and why
