# The viewer inside a container (docker/README.md, "Watching a run"): it binds every interface
# of the container's own network namespace, because a published port reaches the container on
# its network interface, not on its loopback. The host side stays loopback-only: run.sh --view
# and compose's `view` service publish it as 127.0.0.1:8765:8765 (only this host's Foxglove).
viewer:
  ros__parameters:
    host: 0.0.0.0
