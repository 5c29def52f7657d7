# loco_estimator node parameters (python -m loco_estimator.node --ros-args --params-file config/loco_estimator.yaml).
loco_estimator:
  ros__parameters:
    use_sim_time: true           # time from the sim's /clock (false against a real PCC)
    scenario_file: ""            # empty: take the scenario from the latched `scenario` topic
    estimator_kind: scenario     # scenario | simplified | full | both
    radar_timeout_s: 0.1         # radar older than this -> RADAR_STALE (the offline loop's default)
    sync: stamp                  # stamp (lock-step, deterministic) | latest (real time, real PCC)
    wait_for_subscribers: 0      # matched `estimate` subscribers (one fewer on `estimate/full`) before subscribing to the sensors
    start_timeout_s: 60.0
