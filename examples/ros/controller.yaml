# Parameters of the controller node (bonnbot-opt ros controller --ros-args --params-file controller.yaml).
# Every key is section.key of bonnbot_opt.ros.config; keys left out take the TOML (--config) or the defaults.
# Live (ros2 param set applies them after the start-up checks): safety.*, controller.min_speed,
# controller.speed_filter_s, controller.trajectory_dt, controller.trajectory_keepalive_s,
# controller.max_weeds_per_message, controller.markers_rate, controller.diagnostics_rate; all others are read-only.
controller:
  ros__parameters:
    platform:
      model: kinematic          # trapezoidal moves with a_max: what drives can follow
      heads: 4
      robot_speed: 0.5          # m/s, nominal; the node uses odometry/filtered's speed
    run:
      assign: joint
    tool:
      x: 0.0                    # m, first axis on base_link
      y: -0.65                  # m, stroke coordinate 0 on base_link
    frames:
      world: map
      base: base_link
    safety:
      odometry_timeout_s: 0.2   # s: older odometry closes every valve and holds the heads
      drive_auto_reset: false   # after a drive fault wait for the ~/reset service
    controller:
      profile_method: qp
      commit_horizon_s: 0.15
      deadline_s: 0.05
      min_speed: 0.05           # m/s: slower counts as stopped (hold)
      diagnostics_rate: 1.0     # Hz
