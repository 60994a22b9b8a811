# UR5 with example-robot-data's parallel gripper, carrying a slim scissor cutter that reaches past the fingers.
# Frames: the base frame is the URDF root (z up); the TCP is the cutter's closing point with
# z = approach, x = along the peduncle at the cut, y = across the open jaws.
name: ur5
urdf: ur_description/urdf/ur5_gripper.urdf
srdf: ur_description/srdf/ur5_gripper.srdf
joint_names: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint, wrist_3_joint]
mount:                      # T_world_base: base on a trolley, 0.8 m above the greenhouse floor
  xyz: [0.0, 0.0, 0.8]
  rpy: [0.0, 0.0, 0.0]
flange_frame: tool0
analytic_ik: ur5            # closed-form IK (ur-analytic-ik), checked against the URDF at load
tcp:                        # T_flange_tcp: the cutter's jaws, 6 cm beyond the finger tips
  xyz: [0.0, 0.0, 0.12]
  rpy: [0.0, 0.0, -1.5707963267948966]   # TCP y = tool0 x (the fingers' opening axis)
tool_geometries: [tool0_0, tool0_1, tool0_2]   # fingers and palm of the URDF gripper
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
  - name: cutter_arm          # back to the palm
    kind: box
    size: [0.010, 0.016, 0.0705]
    pose: {xyz: [0.0, 0.0, -0.07225]}
q_home: [0.0, -2.2, 2.0, 0.2, 1.5707963267948966, 0.0]
limits:
  lower: [-3.14159, -3.14159, -3.14159, -3.14159, -3.14159, -3.14159]      # [rad]
  upper: [3.14159, 3.14159, 3.14159, 3.14159, 3.14159, 3.14159]            # [rad]
  velocity: [3.0, 3.0, 3.0, 3.0, 3.0, 3.0]                                 # [rad/s], URDF: 3.15-3.2
  acceleration: [6.0, 6.0, 8.0, 10.0, 10.0, 10.0]                          # [rad/s^2]
  jerk: [500.0, 500.0, 650.0, 800.0, 800.0, 800.0]                         # [rad/s^3], ~12 ms ramps
wrist_camera:               # D405-like close-look camera (look, then cut: harvest.pick.look)
  mount:                    # T_flange_camera, OpenCV axes; 5 cm beside and 10 cm behind the TCP, looking along the approach (TCP z)
    xyz: [0.0, 0.05, 0.02]
    rpy: [0.0, 0.0, -1.5707963267948966]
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
