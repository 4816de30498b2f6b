# Parameters of the escort nodes: the same file for `escort-sim --ros-args --params-file`,
# `escort-agent ... --ros-args --params-file`, `escort-launch --params-file` and
# `ros2 launch escort_bringup escort.launch.py`. Values are the defaults of the config tree
# (escort_sim/config.py); tests/test_ros_params.py fails if this file drifts from it.
#
# Sections: `/**` = every node (the config tree: physics, sensors, team -- the simulator and
# every escort must agree on it); `escort_sim` = the simulator node; `/*/*` = nodes one
# namespace deep, i.e. the escorts /escort_<k>/escort_<k>.
/**:
  ros__parameters:
    world:
      size: 50.0
      dt: 0.2
      substeps: 4
    payload:
      radius: 1.5
      speed: 0.25
      goal_distance: 20.0
      social_force: false
      transform: false
      transform_freq: 0.5
      transform_max_radius: 2.5
      control: "line"
      goal_tolerance: 1.0
      beacon_radius: 0.5
    obstacles:
      count: 50
      radius: 0.5
      max_speed: 1.0
      desired_speed: 0.77
      desired_speed_std: 0.0
      relaxation_time: 0.7
      potential_strength: 7.8
      potential_range: 1.0
      ellipse_step_time: 0.4
      cutoff: 5.0
      vision_angle_deg: 200.0
      out_of_view_weight: 0.0
      fluctuation_std: 0.0
      spawn_min_payload_distance: 4.6
    escorts:
      count: 3
      count_min: 0
      churn_prob: 0.0
      max_count: 8
      radius: 0.5
      max_speed: 3.0
      spawn_min_distance: 2.5
      spawn_max_distance: 3.5
    lidar:
      n_beams: 512
      max_range: 8.0
      history: 3
    reward:
      step: 0.01
      goal: 1.0
      collision: -1.0
      cordon_coef: 0.05
      cordon_radius: 5.0
      progress: 1.0
    episode:
      max_steps: 500

escort_sim:
  ros__parameters:
    # Run seed: episode j is seeded from (seed, j) exactly as in EscortEnv
    seed: 0
    # Episodes to run, then exit (0 = forever)
    episodes: 0
    # lockstep (wait for every escort's reply each step) or realtime (fixed-rate timer, latest
    # command)
    mode: "lockstep"
    # realtime: real-time factor (1.0 = one step per world.dt of wall time, i.e. 5 Hz; 2.0 = twice
    # as fast)
    rate: 1.0
    # lockstep: seconds to wait for an escort's reply before it idles for that step
    step_timeout: 0.5
    # watchdog: an escort that has left a scan triple unanswered for this long is suspended (it
    # stays in the world and idles; lockstep stops waiting for it); >= step_timeout in lockstep
    escort_timeout: 0.5
    # seconds an escort may stay suspended before it is taken out of the world (it rejoins,
    # spawned anew, when it answers again)
    escort_remove_timeout: 2.0
    # rate limit: commands accepted per escort and step (more are rejected as 'rate' before any
    # other work)
    commands_per_step: 8
    # MCAP path to record this run to ("" = no recording)
    record: ""
    # pause the recording (with record:=); may be set while the simulator runs, e.g. ros2 param
    # set /escort_sim record_paused true: paused steps are not written, the summary lists the spans
    record_paused: false
    # hold the first episode until escorts 0..K-1 have joined, then spawn them in slot order
    # exactly as EscortEnv does (lockstep parity runs, benchmarks); 0 = start at once
    wait_for_escorts: 0
    # seconds after which an escort whose scan subscriptions have not matched is reported (once;
    # it is never added without them)
    join_timeout: 2.0
    # seconds between polls of the ROS graph for escorts joining and leaving
    graph_period: 0.1
    # publish /escort_sim/markers (rate-limited to markers_rate)
    markers: true
    # maximum marker publications per wall second
    markers_rate: 10.0
    # stop after this many control steps in total (0 = no limit; benchmarks and smoke runs)
    steps: 0
    # write the run summary (episodes, statistics, timings) as JSON to this file at exit ("" =
    # don't; its folder must exist and be writable, checked at start)
    summary_file: ""
    # seconds to wait before the first step (lets a viewer or recorder connect)
    start_delay: 0.0

/*/*:
  ros__parameters:
    # escorts read no clock on their control path (they echo the scan stamps): sim time only
    # adds a /clock wake-up per step; true makes get_clock() follow the simulator (docs/ros.md)
    use_sim_time: false
    # TorchScript policy file, or "untrained" (an exported untrained network, demo only); the
    # --policy option wins over this
    policy: "untrained"
    # publish geometry_msgs/TwistStamped on cmd_vel_stamped echoing the scan stamp (exact step
    # matching); false = plain Twist on cmd_vel
    stamped: true
    # architecture of the 'untrained' policy
    arch: "compact"
    # stop (exit 1) after this many consecutive non-finite or over-speed policy outputs (0 =
    # never)
    max_bad_outputs: 25
    # seconds without scans and without the simulator on the graph before the escort reports it
    # lost
    sim_loss_timeout: 5.0
    # exit (status 1) when the simulator is lost instead of waiting for it to come back
    exit_on_sim_loss: false
    # seconds to listen, before publishing, for another node already sending this escort's
    # commands (then exit 2: the id is taken; 0 = no check)
    id_check: 1.0
