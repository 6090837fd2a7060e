# The embedded default data: a procedural town driven through by a spinning LiDAR.
# Segments are archived by the `simulate` stage under `root` (a DVC output).
source: sim
root: ${paths.sim}           # simulate writes here; preprocess reads data.root
sim:
  num_segments: 10
  frames_per_segment: 60
  # Per-point moving flag: speed over ground above the paper's dynamic thresholds
  # (5 km/h vehicles, 3 km/h pedestrians, cyclists and others), the same as the masks'.
  moving_speed_vehicle_mps: ${preprocess.dynamic_vehicle_mps}
  moving_speed_other_mps: ${preprocess.dynamic_other_mps}
  world:
    blocks_x: 3
    blocks_y: 3
    block_size_m: 75.0
    lanes_per_direction: 1
    avenue_lanes_per_direction: 2   # the middle road of each axis is an avenue
    avenue_median_width_m: 1.5      # with a raised median (0: none)
    avenue_lane_width_m: 3.2        # avenue lanes are narrower than a street's
    lane_width_m: 3.5
    parking_width_m: 2.3
    sidewalk_width_m: 3.0
    curb_height_min_m: 0.08       # curb heights, drawn per road side
    curb_height_max_m: 0.25
    sidewalk_cross_slope_min: 0.01  # sidewalks rise away from the curb (rise over run)
    sidewalk_cross_slope_max: 0.03
    driveway_spacing_m: 30.0      # mean spacing of driveway ramps along a road side
    road_fall_m: 0.12             # where the road falls away, the carriageway sits this much lower
    max_sidewalk_rise_m: 0.3      # ... but the sidewalk never more than this above the road
    curve_radius_m: 25.0
    num_dead_ends: 1
    dead_end_length_m: 45.0
    signal_probability: 0.65
    speed_limit_mps: 13.9
    heightfield_resolution_m: 0.15
    terrain_slope: 0.02
    terrain_bump_amplitude_m: 0.3
    terrain_bump_wavelength_m: 45.0
    num_moving_vehicles: 118
    num_parked_vehicles: 1000    # at most every parking spot of the town (all of them here)
    num_pedestrians: 400
    num_cyclists: 40
    standing_pedestrian_fraction: 0.15
    pull_out_rate_per_s: 0.05
    ego_max_speed_mps: 12.0
    warmup_s: 20.0
  # Waymo top-LiDAR geometry; the demo uses 1024 instead of 2650 azimuth steps.
  lidar:
    num_beams: 64
    inclination_min_deg: -17.6
    inclination_max_deg: 2.4
    beam_spacing: waymo
    azimuth_steps: 1024
    max_range_m: 75.0
    min_range_m: 0.5
    range_noise_std_m: 0.02
    dropout_prob: 0.03
    mount_xyz_m: [1.43, 0.0, 2.18]
    rate_hz: 10.0
