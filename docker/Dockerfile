# coto on the official ROS 2 Jazzy image: builds the workspace with the image's own ROS (not the PyPI wheels)
# and runs any node of the graph.   docker build -f docker/Dockerfile -t coto:jazzy .
FROM ros:jazzy-ros-base

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive \
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    PIP_BREAK_SYSTEM_PACKAGES=1 \
    PIP_NO_CACHE_DIR=1

RUN apt-get update && apt-get install -y --no-install-recommends \
      python3-pip python3-numpy python3-yaml python3-matplotlib python3-tqdm \
      ros-jazzy-nav-msgs ros-jazzy-geometry-msgs ros-jazzy-rosgraph-msgs \
    && rm -rf /var/lib/apt/lists/*

# The image's Python is 3.12. Torch is pinned; pass PyTorch's CPU wheel index as TORCH_INDEX_URL to get the
# small CPU build (without it pip takes PyPI's default build, which bundles CUDA and is several GB).
ARG TORCH_INDEX_URL=""
RUN pip3 install ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"} torch==2.13.0 \
    && pip3 install pybullet==3.2.7 casadi==3.8.2 gymnasium==1.4.0 mcap==1.6.0 mcap-ros2-support==0.6.0 \
         tensorboard==2.22.0

WORKDIR /coto
COPY ros_ws/src ros_ws/src
COPY results results
RUN source /opt/ros/jazzy/setup.bash \
    && cd ros_ws && colcon build --event-handlers console_direct- \
    && rm -rf build log

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "run", "coto_sim", "sim"]
