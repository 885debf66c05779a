# Parameters of the coto_planner `planner` node: the PlannerConfig fields (SI units; design.md §2).
#   ros2 run coto_planner planner --ros-args --params-file <this file>
# Also read by PlannerConfig.from_yaml, so `coto evaluate --mode to --planner-config <this file>` uses it.
# Floats keep a decimal point (1.0e-06, not 1e-06): ROS rejects an integer for a double parameter
# and YAML 1.1 reads 1e-06 as a string.
/**:
  ros__parameters:
    # fixed frame of states, goals and planned paths (REP 105)
    frame_id: odom
    # N: number of collocation intervals of the plan (range [1, 200])
    horizon_steps: 20
    # dt: length of one collocation interval (CarFlagRun control step) [s] (range [0.005, 1.0])
    step_s: 0.05
    # rear axle to steering hinges [m] (range [0.05, 5.0])
    wheelbase_m: 0.325
    # rear axle to the tracked point, the chassis centre of mass [m] (range [0.0, 5.0])
    rear_axle_to_com_m: 0.2
    # |v| bound (CarFlagRun action bound) [m/s] (range [0.01, 20.0])
    max_velocity_mps: 3.0
    # |delta| bound (CarFlagRun action bound) [rad] (range [0.01, 1.5])
    max_steering_rad: 0.7
    # |delta_dot| bound; the racecar hinge covers 0.58 of a 0.7 rad step in one 0.05 s control step
    # (about 12 rad/s on average, a first-order lag of 0.028 s), so 8 rad/s keeps the planned steering
    # motion within what the hinge can follow [rad/s] (range [0.01, 100.0])
    max_steering_rate_radps: 8.0
    # a_max: bound on the planned speed change, |v_0 - v_measured| <= a_max*dt and |v_{k+1} - v_k| <=
    # a_max*dt, with v_measured the car's signed forward speed (the racecar accelerates at ~5-6 m/s^2);
    # 0 = off, the paper's kinematic model in which the speed changes instantly [m/s^2] (range [0.0,
    # 1000.0])
    max_acceleration_mps2: 0.0
    # alpha: terminal weight on the x error [1/m^2] (range [0.0, 1000000.0])
    weight_x: 1.0
    # beta: terminal weight on the y error [1/m^2] (range [0.0, 1000000.0])
    weight_y: 1.0
    # gamma: terminal weight on the heading error (0: a flag has no heading) [1/rad^2] (range [0.0,
    # 1000000.0])
    weight_heading: 0.0
    # weight of sum(v_k^2) [s^2/m^2] (range [0.0, 10.0])
    velocity_regularisation: 0.001
    # weight of sum(omega_k^2) [s^2/rad^2] (range [0.0, 10.0])
    steering_rate_regularisation: 0.001
    # weight of the running cost dt * sum_k |p_k - g|^2; 0 = the paper's terminal-only cost (not in the
    # paper when > 0) [1/(m^2 s)] (range [0.0, 1000000.0])
    stage_distance_weight: 0.0
    # a goal counts as reached within this distance (time-to-goal) [m] (range [0.01, 10.0])
    goal_radius_m: 0.2
    # NLP solver: fatrop (structure-exploiting) or ipopt
    solver: fatrop
    # a solve longer than this is late: the previous plan, shifted, is returned (degraded); half the
    # 0.05 s control period, leaving the rest for simulation and messaging [s] (range [1e-06, 10.0])
    time_budget_s: 0.025
    # start each solve from the previous solution shifted by one stage
    warm_start: true
    # solver convergence tolerance (KKT error and constraint violation) (range [1e-12, 0.1])
    tolerance: 1.0e-06
    # iteration limit of a cold solve (range [1, 10000])
    max_iterations_cold: 200
    # iteration limit of a warm solve (range [1, 10000])
    max_iterations_warm: 50
    # initial barrier parameter of a cold solve (solver default) (range [1e-12, 1000.0])
    barrier_init_cold: 0.1
    # initial barrier parameter of a warm solve: the guess is near-optimal, a large barrier would push it
    # back into the interior and waste iterations (range [1e-12, 1000.0])
    barrier_init_warm: 0.001
    # how far a warm guess is pushed inside its bounds (a cold start uses the solvers' 1e-2) (range
    # [1e-12, 0.5])
    bound_push_warm: 1.0e-06
    # a warm start whose first stage is farther than this from the measured position is dropped and the
    # solve starts cold, as after a reset: the shifted plan is no guess for a teleported car, and from a
    # far-off guess fatrop can iterate without end [m] (range [0.0, 10000000.0])
    warm_start_max_offset_m: 10.0
    # hard bound on one plan in the planner node: a solve still running after max(this, time_budget_s)
    # is abandoned, its worker process killed and replaced, and the previous plan, shifted, is returned
    # (degraded); fatrop has no wall-time limit of its own [s] (range [0.001, 600.0])
    solve_timeout_s: 0.5
    # planner node: at most this many solves in any failed_solve_window_s may run past the hard bound (each
    # costs solve_timeout_s of solver CPU and a new worker, about a second of CPU in all); once this many
    # have, each request is answered at once with the previous plan shifted (degraded, status "solver
    # paused: ...") without solving, until the oldest leaves the window [count]; 0 = no limit. Late solves
    # and requests that fail validation are not counted (they cost at most the time budget) (range [0, 1000])
    failed_solve_limit: 3
    # planner node: the sliding window of failed_solve_limit [s] (range [0.1, 3600.0])
    failed_solve_window_s: 30.0
    # how the planned steering becomes the steering target: planned (delta_1 as is), end_lag_compensated
    # (the hinge reaches delta_1 at the end of the step) or mean_lag_compensated (its mean angle over the
    # step is delta_1, as backward Euler assumes)
    steering_command: mean_lag_compensated
    # time constant of the steering hinge as a first-order lag (measured on CarFlagRun) [s] (range [0.0,
    # 1.0])
    steering_lag_s: 0.028
    # plan stage whose velocity is commanded (0: this step; k > 0 looks ahead k steps) (range [0, 199])
    velocity_command_stage: 0
    # TO controller: start cold when the goal moves (a new flag): the shifted plan aims at the old flag,
    # and a cold start with the cold options has the shorter tail
    cold_start_on_new_goal: true
    # when a solve fails or its plan closes less than stall_progress_ratio of the distance the horizon allows
    # (a saddle or poor local minimum, e.g. creeping with the goal abeam), retry cold from this many
    # constant-input rollouts and keep the cheapest plan (0: never) (range [0, 6])
    escape_attempts: 2
    # a plan is stalled when it closes less than this share of min(distance - goal radius, v_max * N * dt)
    # (range [0.0, 1.0])
    stall_progress_ratio: 0.5
    # plan requests the middleware keeps waiting while one is served (KEEP_LAST): beyond it the oldest waiting
    # request is dropped without an answer (range [1, 10000]; node only, read at start-up)
    service_queue_depth: 10
    # executor of the node: 'events' (rclpy.experimental.EventsExecutor, C++: least CPU and latency per
    # callback), 'single' (SingleThreadedExecutor) or 'auto' (events when this rclpy has it); node only, read
    # at start-up (launch_graph.sh runs a lock-step graph's planner on events)
    executor: single
