# harvest plan / simulate: how a frame becomes a pick (harvest.pipeline.PipelineConfig)
method: auto                 # perception: auto (TPMv2, geometric fallback) | tpmv2 | geometric
max_targets: 3               # candidate bunches tried, best first
min_score: 0.3               # detections below this are obstacles only
reach: 1.0                   # [m] bunches farther from the base origin are skipped (IK decides the rest)
ripe_min: 0.5                # harvest rule: a truss is a target only if ripeness - ripe_k * sigma >= ripe_min
ripe_k: 1.5                  #   (0 green .. 1 red, 0.5 = half-way; from labels sigma is 0)
ripe_fruit_min: 0.2          #   and every fruit whose colour was measured is past breaker (>= this)
w_ripeness: 1.0              # target ranking weights (among ripe trusses)
w_visibility: 0.5
w_score: 0.5
w_facing: 0.5               # peduncle pointing at the robot: easier approach
comfort: 0.75               # [m] farther bunches rank lower by w_reach per meter
w_reach: 2.0
use_cloud: true              # add the frame's own point cloud as obstacles (leaves, wires, neighbours)
hidden_stems: true           # vertical lines in the cloud (stems, twine) continue through the space no frame carved
unseen_space: false          # all of that space is an obstacle (behind surfaces, outside the views); cells: motion.yaml unseen_voxel
unseen_outside_view: true    #   cells outside every frame's picture are unknown too (false: only behind what a frame saw)
push_leaves: true            # no way in with every cloud point hard: plan again with the non-line-like points (leaves) pushed aside
leaf_speed: 0.5              # fraction of the velocity/acceleration limits while pushing through leaves
labels_points_dilation: vertical  # --use-labels: only sparse cloud voxels on vertical lines (twine, stems) keep whole-voxel clearance; frames: motion.yaml points_dilation
perception_margin: 0.01      # [m] fallback extra motion margin from perception when detections carry no sigma3d
margin_k: 1.0                # with sigma3d: extra margin = clip(margin_k * sigma(P3, P4 of the target; median of the rest), margin_lo, margin_hi)
margin_lo: 0.002             # [m]
margin_hi: 0.01              # [m]
fruit_margin_hi: 0.006       # [m] cap for the target's own fruits (clip(margin_k * their median sigma))
cut_candidate_budget: [16, 6, 4]  # cut poses searched for the 1st, 2nd, 3rd.. target tried (fail fast)
cloud_voxel: 0.02            # [m]
cloud_min_range: 0.16        # [m] sensor minimum range: nearer depth is junk (per camera: set it here)
cloud_max_range: 1.2         # [m] depth beyond this is background
cloud_min_support: 8         # depth samples a voxel's 3x3x3 neighbourhood needs (speckle / flying pixels)
self_filter_pad: 0.04        # [m] points this close to the robot at q_start are the robot (self-filter)
cloud_explain_k: 0.0         # points within fruit/peduncle radius + floor + k * sigma3d are the skeleton's own (0: nominal geometry only)
cloud_explain_floor: 0.012   # [m] depth noise + voxel centroid offset; stem points are never dropped
cloud_explain_max: 0.02      # [m] cap on the k * sigma3d part (a fruit 5-7 cm off would explain away ~15 cm around it)
fit_stems: true              # follow each detected bunch's stem through the cloud (lean, bend), floor to wire
stem_z_range: [-0.35, 1.25]  # [m] base-frame heights a stem spans (floor, wire)
keep_verticals: true         # cloud points near a cut zone that continue vertically (twine) stay obstacles
keep_verticals_reach: 0.1    # [m] from each candidate's P3
stem_radius: 0.007           # [m] assumed for detected stems
peduncle_radius: 0.004       # [m] assumed for detected peduncles
default_fruit_radius: 0.025  # [m] when a detection has no fruit radius
look:                        # look, then cut (harvest.pick.look.LookConfig)
  mode: auto                 # auto: look when the cut zone is unsure | always | never (harvest plan --look)
  cut_capture: 0.010         # [m] how far off the peduncle the open jaws still close on it
  sigma_k: 1.5               # cut when max sigma3d(P3, P4) <= cut_capture / sigma_k (6.7 mm), else look
  max_looks: 2               # looks per pick
  look_past_blocked: true    # no way in where the far frame puts every target: look at the first anyway
  next_after_lost: true      # a look that does not find its target again: the far frame's next target, looked at or cut in turn
  max_cut_sigma: 0.03        # [m] after the looks, cut only where the cut zone is known this well (no view measured it: no cut)
  distances: [0.28, 0.32, 0.24]       # [m] camera to the cut zone (15-35 cm, inside the D405's range), preferred in order
  azimuths_deg: [0.0, -25.0, 25.0, -50.0, 50.0]   # about the cut zone -> robot direction
  elevations_deg: [0.0, 20.0, -20.0]
  max_tries: 8               # look poses tried (best lines of sight first)
  gate_k: 3.0                # the look frame's target: P3 within clip(gate_k * sigma_far, gate_min, gate_max)
  gate_min: 0.03             # [m]
  gate_max: 0.05             # [m]
  ray_clearance: 0.008       # [m] a cloud point this close to a line of sight blocks it
  surface_voxel: 0.006       # [m] look-frame fruit-surface points kept hard around the cut zone, on this grid (0: off)
  surface_reach: 0.05        # [m] ... within this of the close P3-P4 ...
  surface_pad: 0.02          # [m] ... within this of a modelled fruit sphere of the target ...
  surface_peduncle: 0.008    # [m] ... and not on the peduncle itself
  pose_tol: 0.01             # [m] (and 2 deg) look frame's camera pose vs the wrist camera at --q-start
