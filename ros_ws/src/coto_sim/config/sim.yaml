# Parameters of the coto_sim `sim` node (every one is declared with a description and a range:
# `ros2 param describe /sim <name>` on a full ROS 2 install).
#   ros2 run coto_sim sim --ros-args --params-file ros_ws/src/coto_sim/config/sim.yaml
# The `/**` key applies to the node under any name or namespace.
/**:
  ros__parameters:
    real_time: false          # lock-step (step service, /clock) or 20 Hz on a timer with the latest cmd
    watchdog_timeout_s: 0.2     # [s] real-time mode: brake (v = 0) after this long without a cmd
    auto_reset: true          # real-time mode: start a new episode when one is truncated
    max_candidates: 16        # simulate: refuse larger requests (each candidate is one control step of physics)
    service_queue_depth: 10   # reset/step/simulate requests kept waiting while one is served (oldest dropped beyond)
    seed: 0                   # first episode's seed (-1: unseeded)
    odom_frame: odom
    base_frame: base_link
    executor: single          # events | single | auto (launch_graph.sh lock-step graphs: events)
    env:                      # CarFlagRunConfig (design.md §1 defaults)
      physics_dt: 0.01
      physics_steps_per_control: 5
      episode_steps: 200
      max_velocity: 3.0
      max_steering: 0.7
      wheel_radius: 0.05
      goal_radius: 0.2
      goal_region: square
      goal_square_size: 10.0
      goal_ring_min_distance: 1.0
      goal_ring_max_distance: 5.0
      reward_gamma: 1.0
      action_out_of_range: clip
      drive_motor_max_torque: 20.0
      steering_motor_max_torque: 10.0
      steering_position_gain: 0.3
      steering_velocity_gain: 1.0
      gear_constraint_erp: 0.8
      solver_iterations: 50
      settle_duration: 0.5
      shadow_checkpoint_interval: 2   # simulate(): save every 2nd step, replay 1 step otherwise
