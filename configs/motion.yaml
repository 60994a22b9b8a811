# Motion stage, one section per step (harvest.motion.motion_config.MotionConfig):
# scene, cut pose, IK, OMPL planning, Ruckig timing, validation.
# Units: meters, radians, seconds (the cone angle is in degrees).
scene:  # the planning scene's obstacles
  margin: 0.005                # [m] grows every obstacle (skeleton capsules/spheres, extra primitives, cloud voxels)
  target_fruit_margin: 0.0     # [m] for the target's own fruits/sub-peduncles, which crowd the cut
  pedicel_brush_diameter: 0.006  # [m] the target's own fruit stalks this thin may be brushed by the back of the tool (never by its jaws); 0: all hard
  stem_extension: 0.6          # [m] stem capsule continues this far beyond S1 and below P3: a tomato stem runs floor to wire, and the camera rarely sees all of it
  workspace_radius: 1.3        # [m] obstacles/points farther from the base are dropped
  floor_z: -0.05               # [m] floor slab top in the base frame (null: none)
  points_voxel: 0.02           # [m] cloud obstacle voxel size
  points_dilation: sparse      # how cloud voxels keep the margin: sparse (few occupied neighbours, e.g. a twine's scattered returns: by whole voxels; densely measured: the margin alone) | vertical (only sparse ones on vertical lines grow; labels plans: pipeline.yaml) | voxel (all grow) | exact (none)
  points_clear_radius: 0.05    # [m] cloud points this close to the cut point are ignored (leaves get pushed aside), unless on a curved surface (a fruit)
  points_skeleton_clear: 0.01  # [m] cloud points on modelled skeleton geometry are ignored
  unseen_voxel: 0.04           # [m] cells of the unseen space (what no depth ray carved is an obstacle; pipeline.yaml unseen_space)
  unseen_reach: null           # [m] unseen cells farther than this from the cut point are dropped (null: none)
cut_pose:  # the cut-pose search (harvest.motion.cut_pose)
  cut_distance: 0.03           # [m] from the stem (P3) along P3-P4
  cut_fraction_range: [0.05, 0.95]  # the cut stays within these fractions of |P3P4|
  cut_distance_offsets: [0.0, -0.004, 0.004, -0.008, 0.008, -0.012, 0.012, -0.016, 0.016, -0.02, 0.02, -0.024, 0.024, -0.028, 0.028]  # [m] alternative cut points when crowded
  offset_weight: 30.0          # [1/m] ranking cost of moving the cut (1 cm ~ 0.3 rad off the cone axis)
  approach_cone_deg: 90.0      # [deg] about the horizontal robot->plant direction (90: a hemisphere)
  approach_angles: 32          # approach directions sampled around the peduncle tangent
  approach_tilts_deg: [0.0, 20.0, 40.0, 60.0]  # [deg] leans of the approach towards the tangent (both ways)
  tilt_weight: 1.0             # ranking: cost of a tilt relative to the angle off the cone axis
  backoff: 0.10                # [m] pre-cut pose back along the approach
  approach_step: 0.01          # [m] Cartesian IK step of the approach
  approach_tolerance: 0.001    # [m] TCP deviation from the straight approach line allowed when merging IK steps
  max_cut_candidates: 16
  more_cut_candidates: 64      # IK reached poses but every arm pose or approach was blocked: search this many, try the new ones (0: off)
  cut_separation_deg: 25.0     # [deg] the cut poses tried by IK are spread over approaches this far apart (0: by cost only)
  refine_seeds: 4              # no grid pose free: search finer about this many least-blocked ones (0: off)
  refine_rounds: 1             # local grids, each at half the spacing of the one before
  retreat: true
  rail_axis: [0.0, 1.0, 0.0]   # the platform's rail, along the row (base frame)
  rail_range: 0.6              # [m] farthest rail shift searched when no cut pose is reachable (0: no search)
  rail_step: 0.05              # [m] rail shifts tried, nearest first
ik:  # inverse kinematics
  ik_random_seeds: 10
  ik_max_solutions: 2
  max_goals: 6
planner:  # OMPL and the start state
  name: RRTConnect          # RRTConnect RRT RRTstar InformedRRTstar BITstar KPIECE1 BKPIECE1 LBKPIECE1 FMT BFMT
  planner_time: 3.0            # [s] a guard for slow machines: the iterations end a search first
  planner_iterations: 1000     # OMPL loop iterations per search (repeatable under any load; ~0.3-0.8 s here)
  simplify_time: 0.05          # [s]
  planner_range: 0.0           # [rad] 0 = OMPL default
  plan_resolution: 0.03        # [rad] OMPL motion-check step
  repairs: 2
  seed: 0
  start_escape: 0.3           # [rad] bounded first motion out of soft/perceived obstacles overlapping q_start (0: start_invalid)
timing:  # Ruckig timing
  dt: 0.004                    # [s] trajectory sample period
  blend: true                  # via-velocities through waypoints (re-checked), else stop-and-go
  timing_repairs: 5            # re-timings after a failed dense check; the last is stop-and-go
validate:  # the dense re-check of every trajectory
  check_resolution: 0.01       # [rad] dense validation step
  margin_repair: 0.003         # [m] replan once with this much more margin if even stop-and-go fails the check
