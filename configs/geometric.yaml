# Geometric perception (harvest.perception.geometric: GeometricConfig).
# Units: meters, degrees of hue, pixels. Every key is optional (the dataclass defaults).

# range and depth noise
min_range: 0.15  # [m] nearer depth is ignored (a D435 reports nothing below ~0.17 m).
max_range: 1.0  # [m] farther surfaces are ignored: beyond the arm's reach (~0.85 m).
depth_tol: 0.003  # [m] constant part of the depth agreement tolerance.
depth_tol_z2: 0.008  # [1/m] z^2 part of the tolerance (stereo noise grows with z^2).
tol_noise_factor: 1.0  # The z^2 part is at least this multiple of the frame's measured noise s (sigma = s z^2); 1.0 keeps 0.008 up to s = 0.008 (~p90 of the training frames), so it widens only for a noisier camera.
window_noise_factor: 1.1  # window_rms is at least this multiple of the measured noise at the frame's median depth.

# colour (HSV, hue in degrees; thin structures are classified on a 2x2-binned, 3x3-box
# filtered image to average the sensor noise out)
min_saturation: 0.18  # Plant organs are coloured; greys (walls, floor, sky) are not.
min_value: 0.06  # Too dark to classify.
red_hue: [-30.0, 45.0]  # Red, orange and yellow fruit hues [deg] (wraps below 0).
green_hue: [40.0, 125.0]  # Green organs (leaves, stems, peduncles, calyx, mature-green fruit) [deg].

# fruit finding (harvest.perception.fruits)
fruit_radius: [0.012, 0.04]  # Physical tomato radius range [m] (cocktail to large truss tomatoes).
seed_step: 5  # Grid step of the local sphere fits [px].
window_samples: 7  # Samples per side of a local fit window.
window_fracs: [0.3, 0.55]  # Window half-sizes as fractions of a mid-size fruit's apparent radius (small windows for small or near fruits, large ones for a less noisy curvature).
window_min_valid: 0.4  # Min share of a window's samples with depth near the seed's for a local fit.
window_depth_gate: 0.02  # [m] window pixels farther than this in depth from the seed are ignored.
window_rms: 0.0025  # [m] max RMS residual of a local fit.
vote_radius: 0.01  # [m] candidate centres closer than this vote together.
min_votes: 3
ransac_iterations: 32
max_fit_points: 300
min_fruit_pixels: 40  # A fruit needs at least this many depth pixels on its surface.
disc_scale: 0.9  # Free-space check within this fraction of the projected radius (edges are noisy).
min_support: 0.75  # Min share of disc pixels on the surface (vs. seen behind it).
max_embedded: 0.2  # Max median depth [tolerances] by which the disc's rim lies in front of the sphere (a larger, flatter surface around a sphere hypothesis: a wall or a big leaf, not a fruit).
max_rms_rel: 0.35  # Max sphere-fit RMS as a fraction of the depth tolerance at the fruit's range.
green_min_support: 0.95  # Stricter support for green fruits (a green sphere could be a curled leaf).
green_max_rms_rel: 0.3  # A fit failing the rms_rel limit may still pass the rms_noise one below.
max_rms_noise: 1.8  # Max sphere-fit RMS as a multiple of the depth noise measured on the fruit's own pixels (a sphere's residual is the sensor noise, a curled leaf's is larger).
green_max_rms_noise: 1.5
voxel: 0.003  # [m] voxel grid for the final per-fruit refit (TPD's down-sampling).
outlier_neighbours: 16  # Statistical outlier removal: neighbours per point (TPD's outlier step).
outlier_std: 2.0  # Statistical outlier removal: drop points this many sigmas beyond the mean distance.

# bunches
link_gap: [0.05, 0.025, 0.012]  # [m] fruits whose surfaces are closer than this belong to one bunch; a group breaking the size limits below is re-split with the next, smaller gap.
max_bunch_fruits: 6
max_bunch_extent: 0.2  # [m] largest distance between two fruit centres of one truss.

# stem and skeleton (harvest.perception.stem, .skeleton)
stem_search_up: 0.15  # [m] how far above the bunch's top the stem is searched.
stem_search_down: 0.05  # [m] how far below the bunch's lowest fruit centre the stem is searched.
stem_search_side: 0.1  # [m] how far beside the bunch (horizontally) the stem is searched.
stem_max_angle: 25.0  # [deg] max stem angle from the gravity axis in the image.
stem_max_width: 0.03  # [m] thicker green structures are leaves, not stems.
stem_depth_gate: 0.15  # [m] stem depth must lie this close to the bunch's depth (neighbours are farther).
depth_gap_px: 3  # Green pixels without depth count as structure within this many half-resolution pixels of green pixels with depth (stereo loses blobs of depth on thin stems).
no_depth_evidence: 0.25  # Weight of a thin green pixel without depth as stem evidence (1 with depth near the bunch).
stem_min_coverage: 0.25  # Min share of searched rows on which the stem line is seen to use it.
stem_sure_coverage: 0.45  # Below this coverage the stem is used but the bunch scores as if no stem was seen (a faintly seen line is often another plant's stem or a leaf stalk).
junction_above_top: 0.003  # [m] height of the junction P3 above the uppermost fruit centre.
knee_rise: 0.02  # [m] the knee P4 above the junction P3.
knee_reach: 0.038  # [m] the knee P4 out from the stem (horizontally, towards the fruits).
p5_up: 1.2  # Rachis end P5 above the last fruit's centre, in fruit radii.
p5_back: 1.0
p5_extend: 0.5  # How many spacings P5 runs on per empty slot after the last fruit.
fruit_spacing: [0.011, 0.026]  # [m] range of the flower spacing along the rachis.
first_slot: 0.2  # Where the first fruit's centre projects on the rachis direction, in spacings beyond the knee (it hangs back towards the stem from its pedicel, so this is less than one).
side_weight: 0.5  # Cost of a fruit on the 'wrong' side of the rachis vs. a squared spacing of misplacement.
axis_up_blend: 0.3  # Weight of gravity-up added to the fruit -> pedicel direction for the fruit pose axis.
s1_offset: 0.09  # [m] S1 above S2 along the stem: the middle of the labellers' 7-11 cm (TPMv2 convention).
score_fruit_scale: 1.5  # Bunch score completeness 1 - exp(-(n - 1) / this) for n fruits.
score_no_stem: 0.5  # Score factor when no stem was seen.
score_cut: 0.85  # Score factor when a fruit touches the image border.
depth_search_px: 10  # TPD's +-10 px search for the nearest valid depth of a keypoint.
