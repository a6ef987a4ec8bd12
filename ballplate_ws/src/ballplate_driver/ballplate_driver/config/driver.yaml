# XM430-W210-T current-mode driver (ballplate_driver.driver_node). See docs/hardware.md.
# Load with: --ros-args --params-file <this file>   (float parameters need a decimal point)
ballplate_driver:
  ros__parameters:
    port: /dev/ttyUSB0
    baud_rate: 1000000            # motors set to Baud Rate(8) = 3; the paper does not say
    motor_ids: [1, 2]             # [motor turning plate_x, motor turning plate_y]
    mounting_signs: [1, 1]        # find them with docs/hardware.md, torque off
    zero_offsets: [2048, 2048]    # Present Position with the plate level, ticks
    link_d: 0.056                 # m, Table 2
    link_l: 0.140                 # m, Table 2
    torque_per_amp: 1.3           # eq. 53: tau = 1.3 i - 0.32
    torque_offset: 0.32
    current_limit: 1.0            # A -> Current Limit(38) = 371 units (max 1193 = 3.21 A)
    angle_limits: [0.25, 0.25]    # rad of plate tilt; beyond: zero current on that joint
    command_timeout: 0.1          # s
    rate: 100.0                   # Hz (Sect. 4.3)
    bus_watchdog: 0.1             # s -> Bus Watchdog(98) = 5 (20 ms units)
    return_delay_us: 0.0          # Return Delay Time(9) = 0 (factory 250 = 500 us)
    max_consecutive_errors: 3
    reconnect_period: 1.0         # s
    usb_latency_ms: 4.0           # with the FTDI latency_timer set to 1 ms
    diagnostics_period: 1.0       # s
