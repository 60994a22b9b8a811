# RealSense-like renderer (harvest.scene.render_config.RenderConfig). [low, high] ranges are
# sampled uniformly per frame: these are the domain-randomisation knobs.
distance: [0.25, 0.9]  # Horizontal camera-to-target-bunch distance [m].
height_offset: [-0.25, 0.2]  # Camera height relative to the target bunch's fruits [m].
lateral_offset: [-0.2, 0.2]  # Sideways camera offset (base y) [m].
aim_jitter: 0.06  # Std of the aim point around the bunch centre [m].
pan_deg: 10.0  # Max extra pan / tilt / roll [deg] (uniform +-).
tilt_deg: 12.0
roll_deg: 8.0
target: random  # Which bunch of the target plant to frame: 'random' or 'lowest'.
cameras: [d435, d435_848, d435_424, d435_1280, d405, d405_848, d455, d455_1280]  # Camera models drawn per frame (harvest.scene.camera.CAMERA_MODELS).
heldout_cameras: [d405_848, d455_1280]  # Camera models only the held-out split uses.
focal_jitter: 0.04  # Relative fx/fy jitter (uniform +-).
principal_jitter: 8.0  # Principal point jitter [px] (uniform +-).
time_of_day: [0.0, 1.0]  # 0 = early morning, 0.5 = noon, 1 = late afternoon (sun position, colour temperature).
sun: [0.3, 1.8]  # Direct (sun) light strength.
ambient: [0.15, 0.7]  # Diffuse sky light strength.
exposure: [0.6, 1.5]  # Exposure gain (relative to auto exposure when that is on).
auto_exposure: true  # Scale the exposure so that the mean image level is mid-grey (as the D435's RGB does).
white_balance: 0.12  # Per-channel gain jitter (uniform +-).
colour_jitter: 0.15  # Per-frame hue/brightness jitter of every albedo (uniform +-).
texture: [0.05, 0.35]  # Strength of surface texture noise.
# Appearance styles (issue 26): frames that leave the one look above; 0 = every frame as above.
style_share: 0.0  # Probability that a frame draws a random style (its own random stream).
shading_modes: [smooth, flat, matte, toon]  # smooth: sun, sky, highlights; flat: constant light; matte: no highlights; toon: 3 bands.
heldout_shading: [toon]  # Shading modes only the 'style' split draws (--split style).
part_colour: 0.6  # Styled frames: per-part, per-channel albedo gain exp(U(-x, x)); fruits brightness only.
styled_texture: [0.0, 1.0]  # Texture strength of styled frames.
# Close views (a wrist camera's look at the cut zone; harvest render --view close).
close_share: 0.0  # Probability that a frame is a close view.
close_distance: [0.12, 0.35]  # Camera distance to the target's P3-P4 midpoint [m].
close_yaw_deg: 50.0  # Max sideways angle off the aisle direction [deg].
close_elevation_deg: 35.0  # Max angle above or below the horizontal [deg].
close_roll_deg: 90.0  # Max roll about the optical axis [deg].
close_cameras: [d405, d405_848]  # Camera models of close views.
background_brightness: [0.3, 2.2]  # Gain of the greenhouse background (walls, floor, far glass).
shadows: true  # Cast sun shadows (low-resolution shadow map).
rgb_noise: [0.002, 0.035]  # Read-noise std (fraction of full scale, linear signal; the gamma amplifies it in shadows).
shot_noise: [0.003, 0.03]  # Photon-noise std at full scale (linear signal; grows with sqrt(signal)).
blur: [0.2, 1.2]  # Optical blur std [px].
vignetting: [0.0, 0.4]  # Corner darkening.
baseline: 0.05  # Stereo baseline [m] (replaced by the drawn camera model's).
stereo_focal: 385.0  # IR focal length used for disparity [px] (replaced by the drawn camera model's).
disparity_noise: [0.03, 0.18]  # Disparity noise std [px]; depth noise = z^2 / (f b) * this, i.e. grows with z^2.
correlated_noise: [0.2, 0.8]  # Fraction of the disparity noise that is spatially correlated (blotchy, as on a D435).
edge_hole: [0.2, 0.65]  # Probability that a pixel at a depth edge has no depth.
flying_pixels: [0.05, 0.3]  # Probability that a pixel at a depth edge is a flying pixel (between front and back).
part_dropout: {calyx: 0.3, leaf: 0.05, peduncle: 0.6, stem: 0.35, subpeduncle: 0.85, wire: 0.95}  # Per-part probability of missing depth (thin stems and peduncles fail stereo matching).
thin_width_px: 6.0  # Structures narrower than this in the image lose depth more often, below a third of it always [px].
dropout: [0.0, 0.1]  # Fraction of the image lost in random blobs (sunlight, low texture).
specular_dropout: true  # No depth where a specular highlight saturates the IR images.
shadow_band: true  # The stereo-occlusion band left of foreground objects.
min_depth: 0.17  # [m] below this no depth (replaced by the drawn camera model's).
max_depth: 4.0  # [m] beyond this, no data.
# Regions the 'train' split never sees (harvest.scene.split).
heldout:
  distance: [0.8, 0.9]
  disparity_noise: [0.14, 0.18]
