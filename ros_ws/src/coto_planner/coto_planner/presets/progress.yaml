# Planner preset `progress`: the paper's TO plus a running distance cost dt * sum_k |p_k - g|^2, so that the
# plan makes progress at every stage instead of planning to arrive at the horizon's end (the terminal-only
# cost slows the car into every flag). The speed is still an input that changes instantly.
# TO alone, 20 evaluation episodes: 18.84 +- 1.52 m (paper preset: 13.21); results/README.md has 100.
stage_distance_weight: 1.0
