"""CoTO-PPO: Algorithm 1 of the paper (arbitration core, in-process trainer) and the arbiter node."""
