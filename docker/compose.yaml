# The distributed system as containers: one simulator, N escort agents, one ROS 2 domain.
#
#   docker compose -f docker/compose.yaml up --build sim escort          # sim + escort id 0
#   ESCORT_ID=1 docker compose -f docker/compose.yaml run -d --name escort1 escort   # one more
#
# Each escort agent needs its own id (ESCORT_ID, 0 .. escorts.max_count-1) and runs the policy
# ESCORT_POLICY (default: the shipped 3-escort policy, /app/models/escorts3_obs50.pt in the
# image). Compose gives every replica of `--scale escort=3` the same environment, so scaling
# with --scale alone would start three agents with the same id; start extra agents with
# distinct ESCORT_ID values as above (see docker/README.md).
name: escort-teams

x-ros-env: &ros-env
  ROS_DOMAIN_ID: ${ROS_DOMAIN_ID:-42}
  ROS_AUTOMATIC_DISCOVERY_RANGE: SUBNET
  RMW_IMPLEMENTATION: rmw_fastrtps_cpp

x-image: &image
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: escort-teams:latest
  networks: [ros]
  init: true

services:
  sim:
    <<: *image
    environment:
      <<: *ros-env
    command: ["escort-sim"]

  escort:
    <<: *image
    depends_on: [sim]
    environment:
      <<: *ros-env
      ESCORT_ID: ${ESCORT_ID:-0}
      ESCORT_POLICY: ${ESCORT_POLICY:-/app/models/escorts3_obs50.pt}
    # tests/test_compose.py runs this command with stand-ins for the entry points and checks the
    # arguments with escort-agent's own parser, and that the policy file exists and loads.
    command: ["sh", "-c", "exec escort-agent --id \"$${ESCORT_ID}\" --policy \"$${ESCORT_POLICY}\""]

networks:
  ros:
    driver: bridge
