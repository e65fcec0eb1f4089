# The snhi dataflow: every node, the host it runs on, and its command line. `snhi up` (and `just up`)
# starts the nodes of one host, or of all hosts on this machine, with that host's zenoh config from
# the chosen profile, and appends `--robot <robot> --zenoh-config <file>` to each command.
# Nodes know only their own keys (shared/keys.py); no node names a peer.

robot: tb1

profiles:
  # Everything on this machine, loopback only (the default).
  local:
    router: deploy/zenoh/local-router.json5
    robot: deploy/zenoh/local-peer.json5
    gpu: deploy/zenoh/local-peer.json5
  # A robot and a GPU host on one link: `snhi up --profile two-host --host robot` on the robot,
  # `snhi up --profile two-host --host gpu` on the GPU host (edit the addresses in the files first).
  two-host:
    router: deploy/zenoh/two-host/robot-router.json5
    robot: deploy/zenoh/two-host/robot-peer.json5
    gpu: deploy/zenoh/two-host/gpu-client.json5

nodes:
  - id: router
    host: robot
    zenoh: router          # use the profile's router config rather than the host's
    cmd: snhi router

  - id: recorder
    host: robot
    cmd: snhi record --out {logdir}/all.mcap

  - id: nlp
    host: gpu
    cmd: snhi nlp --map campus

  - id: perception
    host: gpu
    cmd: snhi perception   # the light Mask R-CNN on the CPU; --model resnet50 on a real GPU host

  - id: sim
    host: robot            # stands in for the Turtlebot driver, on the same keys: wheel odometry, no map pose
    cmd: snhi sim --world campus --wheel-odometry

  - id: localizer
    host: robot            # wheel odometry + lasers -> the pose on the map (odom) for onboard and perception
    cmd: snhi localize --world campus

  - id: onboard
    host: robot
    cmd: snhi onboard --world campus --record {logdir}/onboard.mcap
