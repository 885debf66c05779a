# Planner preset `paper`: the trajectory optimizer as the paper describes it, the reference of Table 1.
# Kinematic bicycle with the speed as an input that changes instantly (the measured speed is not pinned),
# terminal cost alpha*dx^2 + beta*dy^2 only. Equal to PlannerConfig's defaults.
#   coto evaluate --mode to --planner-preset paper          (TO alone: results/README.md)
#   coto train --algo coto-ppo --planner-preset paper ...
{}
