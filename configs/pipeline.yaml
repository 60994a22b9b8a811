# harvest plan / simulate: how a frame becomes a pick (harvest.pipeline.PipelineConfig)
method: auto                 # perception: auto (TPMv2, geometric fallback) | tpmv2 | geometric
max_targets: 3               # candidate bunches tried, best first
min_score: 0.3               # detections below this are obstacles only
reach: 1.0                   # [m] bunches farther from the base origin are skipped (IK decides the rest)
w_ripeness: 1.0              # target ranking weights
w_visibility: 0.5
w_score: 0.5
w_facing: 0.5               # peduncle pointing at the robot: easier approach
comfort: 0.75               # [m] farther bunches rank lower by w_reach per meter
w_reach: 2.0
use_cloud: true              # add the frame's own point cloud as obstacles (leaves, wires, neighbours)
perception_margin: 0.01      # [m] extra motion margin when planning from perception (detections are 1-3 cm off)
cloud_voxel: 0.02            # [m]
cloud_max_range: 1.2         # [m] depth beyond this is background
cloud_skeleton_clearance: 0.05  # [m] cloud points this close to a detected skeleton are dropped (detection error is 1-3 cm)
stem_radius: 0.007           # [m] assumed for detected stems
peduncle_radius: 0.004       # [m] assumed for detected peduncles
default_fruit_radius: 0.025  # [m] when a detection has no fruit radius
