# The formation graph with every node in its own container, all on one DDS domain, plus a tools
# container with the real ros2 CLI. Run from the repository root:
#
#   docker compose -f docker/compose.yaml build
#   docker compose -f docker/compose.yaml up --abort-on-container-exit --exit-code-from env
#   docker compose -f docker/compose.yaml run --rm tools ros2 topic echo /gnc/estimate   # second shell
#   docker compose -f docker/compose.yaml run --rm tools ros2 bag info /data/run/bag
#
# The environment node ends the run after `duration_s` of sim time; --abort-on-container-exit then
# stops the others with SIGTERM, on which the recorder closes its bag cleanly.
# Parameters: SCENARIO (default: the worst-case scenario) is mounted as /scenario.yaml in every
# node container; pass a run's resolved RUN_DIR/params.yaml to reproduce a pip-path run exactly
# (its per-run dispersions included). ROS_DOMAIN_ID (default 42) isolates parallel graphs.
# Encrypted, access-controlled variant: add -f docker/compose.secure.yaml (docker/README.md).

x-node: &node
  image: starshade-formation:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  environment:
    ROS_DOMAIN_ID: ${ROS_DOMAIN_ID:-42}
    RMW_IMPLEMENTATION: rmw_fastrtps_cpp
  volumes:
    - ${SCENARIO:-../src/starshade_sim/scenarios/worst_case.yaml}:/scenario.yaml:ro
  networks: [dds]
  # Nodes handle SIGTERM (rclpy ExternalShutdownException); give them time to finish cleanly.
  stop_signal: SIGTERM
  stop_grace_period: 15s

services:
  env:
    <<: *node
    command: ["starshade-env-node", "--ros-args", "--params-file", "/scenario.yaml"]

  shear_sensor:
    <<: *node
    command: ["starshade-shear-sensor-node", "--ros-args", "--params-file", "/scenario.yaml"]

  range_sensor:
    <<: *node
    command: ["starshade-range-sensor-node", "--ros-args", "--params-file", "/scenario.yaml"]

  attitude_sensor:
    <<: *node
    command: ["starshade-attitude-sensor-node", "--ros-args", "--params-file", "/scenario.yaml"]

  estimator:
    <<: *node
    command: ["starshade-estimator-node", "--ros-args", "--params-file", "/scenario.yaml"]

  controller:
    <<: *node
    command: ["starshade-controller-node", "--ros-args", "--params-file", "/scenario.yaml"]

  allocator:
    <<: *node
    command: ["starshade-allocator-node", "--ros-args", "--params-file", "/scenario.yaml"]

  recorder:
    <<: *node
    # The bag goes to ./data/run/bag on the host (the directory must not exist yet: the writer
    # refuses to overwrite a bag).
    command: ["starshade-recorder-node", "--ros-args", "--params-file", "/scenario.yaml",
              "-p", "bag_path:=/data/run/bag", "-p", "stats_path:=/data/run/recorder_stats.json"]
    volumes:
      - ${SCENARIO:-../src/starshade_sim/scenarios/worst_case.yaml}:/scenario.yaml:ro
      - ${DATA_DIR:-./data}:/data

  # Not started by `up` (profile): `docker compose run --rm tools <command>`, e.g.
  # ros2 topic list -t, ros2 topic echo /diagnostics, ros2 bag info /data/run/bag,
  # or the project's own tools: python -m starshade_sim.bag.analysis /data/run/bag --out /data/run/analysis
  # (the scripts/*.py front ends would set up a pip venv; in the image the project is installed)
  tools:
    <<: *node
    profiles: [tools]
    command: ["bash"]
    stdin_open: true
    tty: true
    volumes:
      - ${DATA_DIR:-./data}:/data

networks:
  # One user-defined bridge: DDS multicast discovery works between its containers, and separate
  # IP addresses keep Fast DDS on UDP (its shared-memory transport needs a shared IPC namespace).
  dds:
    driver: bridge
