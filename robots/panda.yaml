# Franka Panda with its hand (fingers locked open), carrying a slim scissor cutter that reaches past the fingers.
# The TCP is 6.6 cm beyond panda_hand_tcp: z = approach, y = finger opening axis (across the jaws),
# x = along the peduncle at the cut.
name: panda
urdf: panda_description/urdf/panda.urdf
srdf: panda_description/srdf/panda.srdf
joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
locked_joints: {panda_finger_joint1: 0.025, panda_finger_joint2: 0.025}   # [m] open, clear of the blades
mount:                      # T_world_base: base on a trolley, 0.8 m above the greenhouse floor
  xyz: [0.0, 0.0, 0.8]
  rpy: [0.0, 0.0, 0.0]
flange_frame: panda_link8
cutter_link: panda_hand     # the cutter inherits the hand's SRDF self-collision exclusions
tcp:                        # T_flange_tcp: the cutter's jaws, 6.6 cm beyond panda_hand_tcp
  xyz: [0.0, 0.0, 0.17]
  rpy: [0.0, 0.0, -0.7853981633974483]
tool_geometries: [panda_leftfinger_0, panda_leftfinger_1, panda_leftfinger_2, panda_leftfinger_3,
                  panda_rightfinger_0, panda_rightfinger_1, panda_rightfinger_2, panda_rightfinger_3]
jaws: [cutter_blade_a, cutter_blade_b]   # the blades: only they must never touch a fruit stalk of the target
cutter:                     # a slim scissor head on an arm, poses in the TCP frame [m]
  - name: cutter_blade_a      # blade plates in the cutting plane (y-z), 3 mm thick along x; open jaws
    kind: box                 # with a 16 mm inner gap, a 25 mm deep throat, tips 6 mm past the TCP
    size: [0.003, 0.008, 0.031]
    pose: {xyz: [0.0015, 0.012, -0.0095]}
  - name: cutter_blade_b
    kind: box
    size: [0.003, 0.008, 0.031]
    pose: {xyz: [-0.0015, -0.012, -0.0095]}
  - name: cutter_head         # pivot and drive
    kind: box
    size: [0.008, 0.032, 0.012]
    pose: {xyz: [0.0, 0.0, -0.031]}
  - name: cutter_arm          # back to the hand
    kind: box
    size: [0.010, 0.016, 0.0730]
    pose: {xyz: [0.0, 0.0, -0.07350]}
q_home: [0.0, -1.3, 0.0, -2.9, 0.0, 1.6, 0.785398]   # tucked: leaves reach 30 cm into the aisle
limits:                     # URDF limits less 0.01 rad; the published Franka velocities,
  lower: [-2.8873, -1.7528, -2.8873, -3.0618, -2.8873, -0.0075, -2.8873]   # half its accelerations
  upper: [2.8873, 1.7528, 2.8873, -0.0798, 2.8873, 3.7425, 2.8873]
  velocity: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
  acceleration: [7.5, 3.75, 5.0, 6.25, 7.5, 10.0, 10.0]
  jerk: [750.0, 375.0, 500.0, 625.0, 750.0, 1000.0, 1000.0]   # 10 % of the published 7500-10000
wrist_camera:               # D405-like close-look camera (look, then cut: harvest.pick.look)
  mount:                    # T_flange_camera, OpenCV axes; 6 cm beside the hand and 10 cm behind the TCP, looking along the approach (TCP z)
    xyz: [-0.042426, 0.042426, 0.07]
    rpy: [0.0, 0.0, -0.7853981633974483]
  model: d405
  width: 640
  height: 480
  fx: 385.0
  fy: 385.0
  cx: 320.0
  cy: 240.0
  depth_scale: 0.0001       # [m] per depth.png unit
  min_depth: 0.07           # [m]
  max_depth: 0.5            # [m]
  baseline: 0.018           # [m] stereo noise model
  stereo_focal: 385.0       # [px]
  disparity_noise: [0.03, 0.12]   # [px] std range
  body_size: [0.042, 0.042, 0.023]  # [m] housing box in the camera frame, a collision object
  body_pose: {xyz: [0.0, 0.0, -0.0115]}
