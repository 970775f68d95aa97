# Starshade formation graph on a real ROS 2 Jazzy install (official ros:jazzy image, Ubuntu 24.04).
#
#   docker build -f docker/Dockerfile -t starshade-formation .        # from the repository root
#
# Why this image exists next to the pip path: apt's ROS has what the PyPI wheels lack — the ros2
# CLI (topic echo, bag info/play), and Fast DDS built with the security plugins (SROS2). See
# docker/README.md. No Docker engine runs on the development machines: this file is kept correct
# by construction (same entry points and parameters as the pip path), not by CI.
FROM ros:jazzy

SHELL ["/bin/bash", "-o", "pipefail", "-c"]

# ROS side from apt: rclpy and the standard messages, the CLI, bag tools (mcap storage), SROS2,
# and the same RMW as the pip path (Fast DDS) — here built with security.
RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-venv python3-pip \
        ros-jazzy-rclpy ros-jazzy-common-interfaces \
        ros-jazzy-ros2cli ros-jazzy-ros2topic ros-jazzy-ros2node ros-jazzy-ros2bag \
        ros-jazzy-rosbag2-storage-mcap \
        ros-jazzy-sros2 ros-jazzy-rmw-fastrtps-cpp \
    && rm -rf /var/lib/apt/lists/*

# The project goes into a venv that *sees* the system site-packages (apt's rclpy via the
# PYTHONPATH of /opt/ros/jazzy/setup.bash, and apt's numpy that rclpy's message modules were
# compiled against). The ros-jazzy-* PyPI wheels are deliberately NOT installed: they would shadow
# apt's rclpy with a second ROS whose Fast DDS has no security plugins, and their bootstrap .pth
# re-executes the interpreter with their own LD_LIBRARY_PATH. Hence `pip install --no-deps` of the
# project and an explicit list of its non-ROS dependencies.
#
# numpy stays at apt's 1.26 (constraints.txt): the generated message C extensions of apt's ROS are
# built against the numpy 1.x ABI and fail to import under numpy 2. The pip path uses numpy 2;
# project code must therefore not rely on numpy-2-only API.
ENV VIRTUAL_ENV=/opt/starshade
RUN python3 -m venv --system-site-packages "$VIRTUAL_ENV"
ENV PATH="$VIRTUAL_ENV/bin:$PATH" \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_CONSTRAINT=/tmp/constraints.txt

COPY docker/constraints.txt /tmp/constraints.txt
RUN pip install \
        scipy 'osqp>=1.0,<2' 'rosbags>=0.11,<0.12' 'jplephem>=2.21' 'de421==2008.1' 'mcap>=1.2' \
        'matplotlib>=3.8' 'tqdm>=4.66' 'dask[distributed]>=2024.1' 'pyyaml>=6' pytest

# The project itself (non-editable): creates the same console scripts as the pip path,
# starshade-env-node ... starshade-recorder-node, in $VIRTUAL_ENV/bin.
WORKDIR /opt/src/starshade
COPY pyproject.toml README.md ./
COPY src ./src
COPY scripts ./scripts
RUN pip install --no-deps . \
    && for n in env shear-sensor range-sensor attitude-sensor estimator controller allocator recorder; do \
         command -v "starshade-$n-node" > /dev/null; \
       done

# Same middleware as the pip path; the domain is chosen per deployment (compose sets it).
ENV RMW_IMPLEMENTATION=rmw_fastrtps_cpp \
    ROS_DOMAIN_ID=0 \
    PYTHONUNBUFFERED=1

# /ros_entrypoint.sh (from the base image) sources /opt/ros/jazzy/setup.bash, then execs the
# command: every container runs one node, e.g.
#   starshade-estimator-node --ros-args --params-file /scenario.yaml
WORKDIR /data
CMD ["bash"]
