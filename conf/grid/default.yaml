# The bird's-eye grid around the ego vehicle: vehicle frame (x forward, y left, z up; origin
# on the ground below the rear axle), metres. Every stage that reads or writes grids uses it.
size_cells: 128                   # cells per side (square grid centred on the ego vehicle)
resolution_m: 0.3333333333333333  # cell side, metres (128 cells: 42.7 m across)
max_point_height_m: 3.0           # returns above this height (vehicle-frame z, metres) are dropped
ego_footprint_x_m: [-0.8, 4.371]  # the ego vehicle's own cells, x from rear to front bumper, metres
ego_footprint_y_m: [-1.0, 1.0]    # the ego vehicle's own cells, y across, metres
