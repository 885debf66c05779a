# Parameters of the coto_arbiter `arbiter` node, with their defaults (SI units).
#   ros2 run coto_arbiter arbiter --ros-args --params-file <this file>
# Every one is read at start-up and read-only afterwards; a name the node does not have is refused.
/**:
  ros__parameters:
    # 'coto' (Algorithm 1), 'to-only' or 'policy-only'
    mode: coto
    # policy candidate is the Beta distribution's mode, not a sample
    deterministic: false
    # drive the sim through its reset/step services (true) or react to its observations at its own rate (false,
    # real-time)
    lock_step: true
    # lock-step: complete episodes to run before the node exits (0: run forever) (range [0, 1000000000])
    episodes: 0
    # lock-step: seed of the first episode, episode i uses first_seed + i (-1: unseeded) (range [-1,
    # 4611686018427387904])
    first_seed: 0
    # deadline for a plan answer [s]; later -> previous plan shifted (range [0.0005, 10.0])
    planner_timeout_s: 0.02
    # lock-step: deadline for a plan that starts cold (an episode's first, a new flag) [s]: a cold solve can take
    # several times a warm one, and in lock-step the sim waits, so the graph then gets the answer the in-process
    # loop gets (0: planner_timeout_s, as for every plan; real time always uses that) (range [0.0, 10.0])
    cold_plan_timeout_s: 0.0
    # deadline for an act answer [s]; later -> TO only (range [0.0005, 10.0])
    learner_timeout_s: 0.02
    # deadline for the shadow simulation [s]; later -> TO (range [0.0005, 10.0])
    simulate_timeout_s: 0.03
    # lock-step: deadline for a step or reset answer [s]; later -> sim absent (range [0.001, 60.0])
    step_timeout_s: 1.0
    # lock-step: how long to wait for the sim at start (and for planner and learner, per mode, which may also join
    # later) [s] (range [0.0, 3600.0])
    startup_timeout_s: 30.0
    # real-time: the sim's control period [s]; three periods without an observation count as "sim absent" (range
    # [0.001, 10.0])
    control_period_s: 0.05
    # name of this arbiter's transition stream (default: its namespace)
    stream_id: ''
    # frame of the sim's car state and goals (REP 105); a goal stamped in another frame, or in none, is refused and
    # the previous valid goal of the episode stays in force
    odom_frame: odom
    # the policy wins only by more than this simulated reward [m] (0: Algorithm 1; negative: a tie band that weakens
    # "never worse than the TO" by up to that much per step; the in-process trainer's --rl-margin) (range [-0.01,
    # 1.0])
    rl_margin: 0.0
    # ask planner and learner about the next control step as soon as the executed candidate's shadow outcome
    # predicts it (used only when the real next state equals the prediction bit for bit)
    look_ahead: true
    # lock-step: the recorder (full node name) that must record this group from its first message: before the first
    # reset, wait (within startup_timeout_s) until its ~/ready says it records every topic of the group ('': start
    # without; the launcher sets /recorder when it records)
    recorder_node: ''
    # executor of the node: 'events' (rclpy.experimental.EventsExecutor, C++: least CPU and latency per
    # callback), 'single' (SingleThreadedExecutor) or 'auto' (events when this rclpy has it)
    executor: auto
