# docker compose -f docker/compose.yaml run --rm sim        the simulated AFLNN circle into ./out
# docker compose -f docker/compose.yaml run --rm hardware   a shell with the camera and the U2D2
# docker compose -f docker/compose.yaml run --rm --service-ports view
#                         the circle in real time with the viewer on the host's 127.0.0.1:8765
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
  view:
    image: ballplate
    environment:
      ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST
    # the host's loopback only (`run` publishes it with --service-ports); inside, the viewer binds
    # the container's interfaces (docker/viewer.yaml), since a published port arrives on them
    ports:
      - "127.0.0.1:8765:8765"
    volumes:
      - ../out:/ballplate/out
    command:
      - bash
      - -c
      - >-
        . /opt/ros/jazzy/setup.bash && . ballplate_ws/install/setup.bash &&
        exec scripts/sim.sh --scenario circle --controller aflnn --realtime --view
        --params docker/viewer.yaml --out /ballplate/out/circle-aflnn-view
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
