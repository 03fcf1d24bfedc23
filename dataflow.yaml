# The default topnav dataflow: every operator on this machine, over Zenoh on loopback.
#
#   topnav run dataflow.yaml                       # start it (Ctrl-C stops everything)
#   topnav run dataflow.yaml --check               # validate, print who runs where
#   topnav run dataflow.yaml --set camera.scene=castle --only camera,teleop,recorder
#
# Format and rules: topnav/transport/dataflow/__init__.py (module docstring) and docs/architecture.md. Parameters not set here keep the
# operator's defaults (its PARAMS; the paper's values come from topnav/params.py).
version: 1
robot: robot                        # key prefix topnav/robot

zenoh:
  endpoint: tcp/127.0.0.1:7447      # the hub: `topnav run` on machine `hub` listens here
  hub: local
  listen:
    local: [tcp/127.0.0.1:0]        # each operator listens on a free loopback port

machines:
  local: {host: 127.0.0.1}
  # A second machine (its own `topnav run dataflow.yaml --machine gpu`) would be
  #   gpu: {host: 192.168.1.20, remote: true, certificate: certs/gpu.pem, private_key: certs/gpu.key}
  # with zenoh.endpoint on a tls/ address of the hub (whose machine gets its own certificate),
  # zenoh.listen.gpu: [tls/192.168.1.20:0] and zenoh.tls: {root_ca: certs/ca.pem}.
  # tests/test_remote.py runs exactly that, with a network namespace as the second machine.

supervisor:
  backoff_initial_s: 0.5            # a crashed operator restarts after 0.5, 1, 2, ... s
  backoff_max_s: 10.0
  max_restarts: 5                   # ... and is given up on after 5 restarts in 60 s
  restart_window_s: 60.0
  stop_timeout_s: 5.0               # on Ctrl-C: SIGINT, 5 s, SIGTERM, 3 s, SIGKILL
  term_timeout_s: 3.0

operators:
  camera:
    machine: local
    params:
      scene: apartment
      seed: 0
      # The first frame waits until these are up (their liveliness tokens), at most
      # wait_timeout_s; a run with fewer operators (--only) sets its own list.
      wait_for: [map, embedding, registration, policy, watchdog, planner]
  embedding:
    machine: local
    params: {model: efficientnet-lite0}
  registration:
    machine: local
    params: {backend: auto, mode: robust}   # auto: xfeat+lighterglue on a CPU or a
                                            # GPU (runtime and precision per device)
  policy:
    machine: local
    params: {model: models/navigator.npz}
  watchdog:
    machine: local                  # eps_distance defaults to topnav.params.EPS_DISTANCE_M
  map:
    machine: local
    params: {}                      # path: a map or memory folder (`navigate --map` sets it)
  planner:
    machine: local
    params: {}                      # goal: a map's node (`topnav navigate --goal` sets it);
                                    # goals: true serves them from planner/goal (ROS 2)
    # Its inputs' deadline follows their measured latency: deadline_factor (3) x the median,
    # within deadline_floor_s (0.5) .. deadline_ceiling_s (1.2); see operators/planner.py.
  recorder:
    machine: local
    params: {out: recordings/run.mcap}
  expert:                           # scripted driver for `topnav teach`, labeller for retrace
    machine: local
    autostart: false
  teleop:
    machine: local
    autostart: false                # started only by name: --only camera,teleop,recorder
  recorded_camera:                  # `topnav replay`: a recording's frames in the camera's place
    machine: local
    autostart: false
  ros2_bridge:                      # a ROS 2 robot in the camera's place (`navigate --robot ros2`);
    machine: local                  # runs in .venv-ros2 (bash scripts/setup-ros2.sh)
    autostart: false
    params: {}                      # topics, speed limits: operators/ros2_bridge.py PARAMS
