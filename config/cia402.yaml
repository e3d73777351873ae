# The CiA 402 drive back end (parallel_platform/hardware/cia402.py): six servo drives in
# cyclic synchronous torque mode (CST, 0x6060 = 10) over CANopen. SI units unless a key says
# otherwise; one number is every drive's, a list of six is per drive (leg order). Every field
# is checked at start-up and a bad one is named with its allowed range.
cia402:
  # -- the bus -----------------------------------------------------------------------------
  interface: virtual            # python-can interface: virtual (in-process), socketcan, pcan, ...
  channel: parallel_platform    # python-can channel: a name for virtual, can0 / vcan0 for socketcan
  bitrate: 1000000              # bit/s, classic CAN (the bus-load check at start-up uses it)
  max_bus_load: 0.7             # worst-case (stuffed) bits per second over the bit rate:
                                # above it the loop's rate is refused at start-up
  simulated_drives: true        # start six simulated drives on the bus (virtual interface only)
  eds_file: ''                  # the drives' EDS/DCF; '': config/cia402_drive.eds (the standard
                                # objects only; use your drive vendor's file on a real bus)
  node_ids: [1, 2, 3, 4, 5, 6]  # CANopen node id of each leg's drive
  # -- scaling -----------------------------------------------------------------------------
  counts_per_revolution: 131072 # position actual (0x6064) increments per motor revolution (2^17)
  velocity_counts_per_revolution: 131072  # velocity actual (0x606C) units per motor rev/s
  gear_ratio: 32.0              # motor revolutions per crank revolution
  direction: 1                  # +1 / -1 per drive: the crank's sense against the motor's
  zero_angle_deg: 0.0           # crank angle at position actual 0 (the drive's home offset)
  rated_torque: 12.0            # N m, motor side: 0x6076 (written in mN m); torques are in
                                # per mille of it (0x6071, 0x6077), 0.384 N m at the crank
  # -- timing ------------------------------------------------------------------------------
  heartbeat_period: 0.02        # s: each drive's heartbeat (0x1017, in ms)
  heartbeat_timeout: 0.06       # s: a drive silent this long is lost (3 heartbeats)
  response_timeout: 0.002       # s, real time: longest wait for a SYNC's TPDOs; a TPDO older
                                # than the command timeout is a fault (lockstep waits 1 s)
  sdo_timeout: 0.5              # s: one SDO transfer of the bring-up
