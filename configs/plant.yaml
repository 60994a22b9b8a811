# Procedural tomato plant (harvest.scene.plant_config.PlantConfig). [low, high] ranges are
# sampled uniformly. Meters, degrees. Robot base frame: z up, the row along y at x = row_x.
row_x: [0.55, 0.75]  # x of the target plant's row [m].
target_y: [-0.05, 0.05]  # y of the target stem at bunch height [m].
floor_z: [-0.55, -0.35]  # Greenhouse floor height [m] (the robot rides a pipe-rail trolley above it).
stem_radius: [0.004, 0.008]  # [m]
stem_z: [-0.35, 1.25]  # Bottom and top of the modelled stem [m] (runs through the whole view).
stem_lean_deg: [0.0, 16.0]  # Lean of the stem from vertical [deg], random direction.
stem_bend: [0.0, 0.05]  # Amplitude of the stem's slow sideways bend [m].
stem_segment: 0.1  # Length of one capsule of the stem tube [m].
bunches: [1, 4]  # Number of bunches on the target plant (inclusive range).
bunch_z: [0.2, 0.7]  # Height of the junction S2 (on the stem axis) [m].
bunch_spacing: 0.11  # Minimum vertical distance between junctions [m].
s1_offset: [0.07, 0.11]  # Arc length of S1 above S2 along the stem [m] (a labeller's choice, so it varies).
peduncle_radius: [0.003, 0.005]  # [m]
knee_length: [0.03, 0.08]  # P3 -> P4 distance [m].
knee_rise_deg: [5.0, 50.0]  # Elevation of the P3 -> P4 direction above horizontal [deg].
peduncle_curvature: [-0.05, 0.2]  # Sideways/upwards bulge of the P3 -> P4 curve, as a fraction of its length.
rachis_length: [0.06, 0.16]  # P4 -> P5 distance [m] (the fruit-bearing part).
rachis_drop_deg: [15.0, 65.0]  # Depression of the P4 -> P5 direction below horizontal [deg].
rachis_twist_deg: 25.0  # Max. azimuth change between P3 -> P4 and P4 -> P5 [deg].
fruit_radius: [0.012, 0.035]  # Mean equatorial fruit radius of a bunch [m].
fruit_radius_spread: 0.12  # Relative per-fruit radius variation (fruits at the tip are smaller).
fruit_oblateness: [0.82, 0.95]  # Polar / equatorial semi-axis ratio.
fruits: [2, 8]  # Fruits per bunch (inclusive range); the six nearest the stem are labelled OA..OF.
fruit_alternation: [0.3, 1.0]  # Probability that a fruit hangs on the other side of the rachis than the one before.
subpeduncle_length: [0.008, 0.022]  # [m]
subpeduncle_radius: 0.0018  # [m]
ripeness: [0.0, 1.0]  # Bunch ripeness, 0 green .. 1 red; fruits near the stem are a little riper.
leaves: [2, 8]  # Compound leaves per plant (inclusive range).
leaf_z: [0.1, 1.0]  # Height where a leaf leaves the stem [m].
leaflets: [5, 9]
leaflet_length: [0.04, 0.13]  # Leaflet length [m] (width is 40-60 % of it).
leaf_length: [0.25, 0.45]  # Length of the leaf's rachis [m].
neighbours: [0, 4]  # Neighbour plants in the same row (inclusive range), alternating -y/+y.
neighbour_spacing: [0.2, 0.5]  # Distance along the row between neighbouring stems [m].
neighbour_bunches: [1, 3]
back_row_offset: [1.3, 1.7]  # Distance behind the target row to the next row [m].
back_row_plants: 7
back_row_spacing: [0.3, 0.45]
background_distance: [3.5, 7.0]  # Distance behind the target row to the greenhouse's far wall [m].
twine_radius: 0.0012  # Support twine running up each stem [m]; 0 disables it.
# Parameter regions the 'train' split never sees; the 'heldout' split draws each frame's chosen
# ones inside them (harvest.scene.split). Each is a sub-range at one end of the field's range.
heldout:
  knee_length: [0.065, 0.08]
  fruit_radius: [0.03, 0.035]
  stem_lean_deg: [12.0, 16.0]
  fruits: [8, 8]
  rachis_length: [0.14, 0.16]
