# SROS2 variant of compose.yaml: authenticated, encrypted, access-controlled DDS (Fast DDS security
# plugins, present in apt's ROS, absent from the PyPI wheels). Use it as an override:
#
#   docker compose -f docker/compose.yaml -f docker/compose.secure.yaml run --rm keystore   # once
#   docker compose -f docker/compose.yaml -f docker/compose.secure.yaml up --abort-on-container-exit --exit-code-from env
#   docker compose -f docker/compose.yaml -f docker/compose.secure.yaml run --rm tools ros2 topic echo /gnc/estimate
#
# Every node runs in its own enclave /starshade/<node name> (--enclave); the keystore is mounted
# read-only. Strategy Enforce: a participant without valid credentials does not start, and
# publishing or subscribing outside docker/security/policy.xml is refused by the middleware.

x-secure-env: &secure-env
  ROS_SECURITY_ENABLE: "true"
  ROS_SECURITY_STRATEGY: Enforce
  ROS_SECURITY_KEYSTORE: /keystore

x-keystore: &keystore ${KEYSTORE_DIR:-./keystore}:/keystore:ro

services:
  keystore:
    image: starshade-formation:latest
    profiles: [tools]
    command: ["bash", "/policy/make_keystore.sh"]
    volumes:
      - ${KEYSTORE_DIR:-./keystore}:/keystore
      - ./security:/policy:ro

  env:
    environment: *secure-env
    volumes: [*keystore]
    command: ["starshade-env-node", "--ros-args", "--params-file", "/scenario.yaml",
              "--enclave", "/starshade/starshade_env"]
  shear_sensor:
    environment: *secure-env
    volumes: [*keystore]
    command: ["starshade-shear-sensor-node", "--ros-args", "--params-file", "/scenario.yaml",
              "--enclave", "/starshade/shear_sensor"]
  range_sensor:
    environment: *secure-env
    volumes: [*keystore]
    command: ["starshade-range-sensor-node", "--ros-args", "--params-file", "/scenario.yaml",
              "--enclave", "/starshade/range_sensor"]
  attitude_sensor:
    environment: *secure-env
    volumes: [*keystore]
    command: ["starshade-attitude-sensor-node", "--ros-args", "--params-file", "/scenario.yaml",
              "--enclave", "/starshade/attitude_sensor"]
  estimator:
    environment: *secure-env
    volumes: [*keystore]
    command: ["starshade-estimator-node", "--ros-args", "--params-file", "/scenario.yaml",
              "--enclave", "/starshade/estimator"]
  controller:
    environment: *secure-env
    volumes: [*keystore]
    command: ["starshade-controller-node", "--ros-args", "--params-file", "/scenario.yaml",
              "--enclave", "/starshade/deadband_controller"]
  allocator:
    environment: *secure-env
    volumes: [*keystore]
    command: ["starshade-allocator-node", "--ros-args", "--params-file", "/scenario.yaml",
              "--enclave", "/starshade/thrust_allocator"]
  recorder:
    environment: *secure-env
    volumes: [*keystore]
    command: ["starshade-recorder-node", "--ros-args", "--params-file", "/scenario.yaml",
              "-p", "bag_path:=/data/run/bag", "-p", "stats_path:=/data/run/recorder_stats.json",
              "--enclave", "/starshade/recorder"]
  tools:
    environment:
      <<: *secure-env
      # The ros2 CLI (and its daemon) create nodes without --enclave: pin them to the tools enclave.
      ROS_SECURITY_ENCLAVE_OVERRIDE: /starshade/tools
    volumes: [*keystore]
