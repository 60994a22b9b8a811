# RealSense-like renderer (harvest.scene.render_config.RenderConfig). [low, high] ranges are
# sampled uniformly per frame: these are the domain-randomisation knobs.
distance: [0.4, 0.6]  # Horizontal camera-to-target-bunch distance [m] (TPMv2 2.1).
height_offset: [-0.12, 0.08]  # Camera height relative to the target bunch's fruits [m].
lateral_offset: [-0.08, 0.08]  # Sideways camera offset (base y) [m].
aim_jitter: 0.04  # Std of the aim point around the bunch centre [m].
pan_deg: 4.0  # Max extra pan / tilt / roll [deg] (uniform +-).
tilt_deg: 4.0
roll_deg: 3.0
target: random  # Which bunch of the target plant to frame: 'random' or 'lowest'.
focal_jitter: 0.02  # Relative fx/fy jitter (uniform +-).
principal_jitter: 4.0  # Principal point jitter [px] (uniform +-).
time_of_day: [0.0, 1.0]  # 0 = early morning, 0.5 = noon, 1 = late afternoon (sun position, colour temperature).
sun: [0.5, 1.3]  # Direct (sun) light strength.
ambient: [0.35, 0.7]  # Diffuse sky light strength.
exposure: [0.75, 1.3]  # Exposure gain (relative to auto exposure when that is on).
auto_exposure: true  # Scale the exposure so that the mean image level is mid-grey (as the D435's RGB does).
white_balance: 0.06  # Per-channel gain jitter (uniform +-).
colour_jitter: 0.08  # Per-frame hue/brightness jitter of every albedo (uniform +-).
texture: [0.1, 0.25]  # Strength of surface texture noise.
background_brightness: [0.6, 1.6]  # Gain of the greenhouse background (walls, floor, far glass).
shadows: true  # Cast sun shadows (low-resolution shadow map).
rgb_noise: [0.002, 0.006]  # Read-noise std (fraction of full scale, linear signal; the gamma amplifies it in shadows).
shot_noise: [0.01, 0.03]  # Photon-noise std at full scale (linear signal; grows with sqrt(signal)).
blur: [0.3, 0.8]  # Optical blur std [px].
vignetting: [0.05, 0.25]  # Corner darkening.
baseline: 0.05  # Stereo baseline [m] (D435i).
stereo_focal: 385.0  # IR focal length used for disparity [px] (D435i at 640x480).
disparity_noise: [0.04, 0.1]  # Disparity noise std [px]; depth noise = z^2 / (f b) * this, i.e. grows with z^2.
correlated_noise: [0.3, 0.7]  # Fraction of the disparity noise that is spatially correlated (blotchy, as on a D435).
edge_hole: [0.3, 0.7]  # Probability that a pixel at a depth edge has no depth.
flying_pixels: [0.1, 0.3]  # Probability that a pixel at a depth edge is a flying pixel (between front and back).
part_dropout: {calyx: 0.3, leaf: 0.05, peduncle: 0.6, stem: 0.35, subpeduncle: 0.85, wire: 0.95}  # Per-part probability of missing depth (thin stems and peduncles fail stereo matching).
thin_width_px: 6.0  # Structures narrower than this in the image lose depth more often, below a third of it always [px].
dropout: [0.0, 0.05]  # Fraction of the image lost in random blobs (sunlight, low texture).
specular_dropout: true  # No depth where a specular highlight saturates the IR images.
shadow_band: true  # The stereo-occlusion band left of foreground objects.
min_depth: 0.17  # [m] below this the D435 returns no data.
max_depth: 4.0  # [m] beyond this, no data.
