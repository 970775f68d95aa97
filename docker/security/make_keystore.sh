#!/usr/bin/env bash
# Create the SROS2 keystore of the formation graph: one keystore (identity + permissions CAs,
# encrypting governance), one enclave per node, and signed permissions from policy.xml.
# Runs inside the image (it needs apt's sros2):
#   docker compose -f docker/compose.yaml -f docker/compose.secure.yaml run --rm keystore
# Output: $KEYSTORE (default /keystore, i.e. ./docker/keystore on the host). Private keys are in
# there: keep it out of git and out of images (docker/Dockerfile.dockerignore excludes it).
set -euo pipefail
KEYSTORE=${KEYSTORE:-/keystore}
POLICY=${POLICY:-/policy/policy.xml}
ENCLAVES=(starshade_env shear_sensor range_sensor attitude_sensor estimator
          deadband_controller thrust_allocator recorder tools)

source /opt/ros/jazzy/setup.bash
if [ ! -d "$KEYSTORE/enclaves" ]; then
    ros2 security create_keystore "$KEYSTORE"
fi
for e in "${ENCLAVES[@]}"; do
    # create_enclave makes the identity (key + certificate) and default permissions ...
    ros2 security create_enclave "$KEYSTORE" "/starshade/$e"
    # ... which create_permission replaces by the signed, restricted ones of the policy.
    ros2 security create_permission "$KEYSTORE" "/starshade/$e" "$POLICY"
done
ros2 security list_enclaves "$KEYSTORE"
