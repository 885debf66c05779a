# The arbiter's record of one control step (Algorithm 1 of the paper; the comparison says what was compared).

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

# What the candidates were compared on (coto_arbiter.comparisons): one-step, lookahead or horizon
string comparison
float64 to_ahead_value      # the value the comparison added to each candidate's reward [m] (NaN: one-step, or
float64 rl_ahead_value      # the world did not answer in time)
float64 comparison_latency  # [s] request -> answer of the comparison's question (plan_values, continuation)
uint32 continuation_policy_version   # horizon: the policy version the policy's continuation drove with
float64[] to_continuation_xy    # horizon: each candidate's continued path, x0, y0, x1, y1, ... [m, odom frame]
float64[] rl_continuation_xy
string degraded_reason      # empty when everything answered in time; otherwise what degraded and why, in words
uint32 degraded_flags       # the same as bits, for programs (coto_arbiter.arbitration.Degradation): 0 = none
uint32 DEGRADED_GOAL_REFUSED=1           # the sim's goal was in another frame: the episode's previous goal used
uint32 DEGRADED_NO_GOAL=2                # ... and there was none yet: nothing to plan toward
uint32 DEGRADED_PLANNER_LATE=4           # no plan within planner_timeout_s
uint32 DEGRADED_PLANNER_FAILED=8         # the planner is absent, refused the request or failed
uint32 DEGRADED_PLANNER_SHIFTED=16       # the previous plan, shifted by one step, stood in for this step's
uint32 DEGRADED_NO_TO_ACTION=32          # no TO candidate at all
uint32 DEGRADED_LEARNER_LATE=64          # no action within learner_timeout_s
uint32 DEGRADED_LEARNER_FAILED=128       # the learner is absent, refused the request or failed
uint32 DEGRADED_NO_POLICY_ACTION=256     # no policy candidate where one was wanted
uint32 DEGRADED_SIMULATE_LATE=512        # no shadow simulation within simulate_timeout_s: the TO executed
uint32 DEGRADED_SIMULATE_FAILED=1024     # the shadow simulation was refused or failed: the TO executed
uint32 DEGRADED_SIMULATE_STALE=2048      # the shadow simulation answered from another step: the TO executed
uint32 DEGRADED_LOOKAHEAD_UNAVAILABLE=4096   # a look-ahead solve failed: compared on the one-step reward
uint32 DEGRADED_SIM_ABSENT=8192          # no step could be run: the sim is absent or did not answer
uint32 DEGRADED_BRAKING=16384            # nothing usable was proposed: v = 0 executed
uint32 DEGRADED_CONTINUATION_UNAVAILABLE=32768   # the horizon's continuations did not come in time: one-step
