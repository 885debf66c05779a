# Published once per finished episode.

std_msgs/Header header
string stream_id
uint32 episode
int64 seed                 # -1 when the episode was not seeded
float64 episode_return
uint32 goals_reached
uint32 steps
float64 policy_share       # share of executed commands chosen from the policy (NaN if not arbitrated)
