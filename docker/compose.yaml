# docker compose -f docker/compose.yaml run --rm sim        the simulated AFLNN circle into ./out
# docker compose -f docker/compose.yaml run --rm hardware   a shell with the camera and the U2D2
services:
  sim:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: ballplate
    # DDS stays inside the container's own network namespace (and on its loopback).
    environment:
      ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST
    volumes:
      - ../out:/ballplate/out
  hardware:
    image: ballplate
    environment:
      ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST
    devices:
      - /dev/video0:/dev/video0
      - /dev/ttyUSB0:/dev/ttyUSB0
    group_add:
      - dialout
      - video
    volumes:
      - ../out:/ballplate/out
    command: ["bash"]
    stdin_open: true
    tty: true
