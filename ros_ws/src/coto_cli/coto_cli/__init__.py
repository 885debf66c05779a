"""The `coto` command line: in-process training, evaluation and reporting for CoTO-PPO."""
