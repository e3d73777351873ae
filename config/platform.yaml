# 6-RUS rotary motion-simulator platform (driving simulator, after Takeda's
# kinematics as used by Yamane et al.). SI units; angles in degrees where the
# key says _deg. Frames: base frame on the floor at the centre of the actuator
# circle, z up; endplate frame at the centre of the spherical joints, z up at
# home. Inertias are [ixx, iyy, izz, ixy, ixz, iyz] about the centre of mass.
#
# Layout: three actuator pairs at 0, 120, 240 deg on a 0.70 m circle, axes
# radial, cranks tangential and pointing away from their partner; spherical
# joints in pairs at 60 +- 12 deg (and every 120 deg) on a 0.50 m circle, so
# that each rod leans over towards the neighbouring pair (crossed layout). At
# home the cranks hang 9.8 deg below horizontal (the home height is 0.10 m
# under the crank-horizontal height, which keeps the raised, tilted corners
# of the workspace in reach). The crossed rods make the platform stiff
# sideways: cond(S) is 4.1 at home (9.0 at worst in the workspace), and with
# the motors held the lowest structural mode (surge-pitch swing) is at
# 36 rad/s. Legs are listed in joint order.
platform:
  gravity: [0.0, 0.0, -9.81]
  home_position: [0.0, 0.0, 0.834461]
  workspace:
    translation: 0.15    # m, surge/sway/heave half range about home
    rotation_deg: 15.0   # roll/pitch/yaw half range about home
  legs:
    - pivot: [0.7, -0.073573, 0.0]
      axis: [1.0, 0.0, 0.0]
      crank_zero_direction: [0.0, -1.0, 0.0]
      endplate_joint: [0.154508, -0.475528, 0.0]
    - pivot: [0.7, 0.073573, 0.0]
      axis: [1.0, 0.0, 0.0]
      crank_zero_direction: [0.0, 1.0, 0.0]
      endplate_joint: [0.154508, 0.475528, 0.0]
    - pivot: [-0.286284, 0.643004, 0.0]
      axis: [-0.5, 0.866025, 0.0]
      crank_zero_direction: [0.866025, 0.5, 0.0]
      endplate_joint: [0.334565, 0.371572, 0.0]
    - pivot: [-0.413716, 0.569431, 0.0]
      axis: [-0.5, 0.866025, 0.0]
      crank_zero_direction: [-0.866025, -0.5, 0.0]
      endplate_joint: [-0.489074, -0.103956, 0.0]
    - pivot: [-0.413716, -0.569431, 0.0]
      axis: [-0.5, -0.866025, 0.0]
      crank_zero_direction: [-0.866025, 0.5, 0.0]
      endplate_joint: [-0.489074, 0.103956, 0.0]
    - pivot: [-0.286284, -0.643004, 0.0]
      axis: [-0.5, -0.866025, 0.0]
      crank_zero_direction: [0.866025, -0.5, 0.0]
      endplate_joint: [0.334565, -0.371572, 0.0]
  crank:                 # crank frame: x along the crank, z along the actuator axis
    length: 0.6
    mass: 6.0
    center_of_mass: [0.3, 0.0, 0.0]
    inertia: [0.01, 0.18, 0.18, 0.0, 0.0, 0.0]
  rod:                   # rod frame: origin at the universal joint, z along the rod
    length: 1.1
    mass: 3.0
    center_of_mass: [0.0, 0.0, 0.55]
    inertia: [0.3025, 0.3025, 0.002, 0.0, 0.0, 0.0]
  endplate:              # endplate frame
    mass: 50.0
    center_of_mass: [0.0, 0.0, 0.0]
    inertia: [4.5, 4.5, 9.0, 0.0, 0.0, 0.0]
  payload:               # seat and driver, endplate frame
    mass: 70.0
    center_of_mass: [0.0, 0.0, 0.45]
    inertia: [6.0, 6.0, 3.0, 0.0, 0.0, 0.0]
  actuator:              # servo + gearbox, at the crank shaft
    torque_limit: 1200.0       # N m (2 g heave at home needs 1101 N m)
    velocity_limit: 6.0        # rad/s
    angle_limits_deg: [-80.0, 80.0]
    rotor_inertia: 20.0        # kg m^2, reflected through the gearbox (a 2e-3 kg m^2
                               # rotor at 100:1). Twice the heave load per actuator: it
                               # keeps dynamic control stable on a compliant gearbox
                               # and the structure's vibration mostly off the encoder
