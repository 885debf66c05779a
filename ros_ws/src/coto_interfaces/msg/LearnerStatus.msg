# Published by the learner whenever its policy changes, and periodically.

std_msgs/Header header
uint32 policy_version
bool training
uint64 transitions_received
uint64 ppo_buffer_size       # policy-chosen transitions waiting for the next update
uint64 bc_buffer_size        # TO-chosen (state, action) pairs waiting for the next update
uint64 updates
float64 last_update_duration # [s]
float64 policy_share         # share of policy-chosen transitions since the last update
float64 episode_return_mean  # over the episodes completed since the last update (NaN if none)
string checkpoint_path       # last checkpoint written (empty if none)
