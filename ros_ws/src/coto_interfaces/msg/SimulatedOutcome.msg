# The result of shadow-simulating one candidate command for one control step from the current state.
# The real simulation is left untouched.

float64 reward
bool goal_reached
Observation observation
CarState state
