# The `simulate` stage: archives the simulated segments of data.sim under paths.sim.
num_workers: 2                    # processes, one segment each
figure_segment: 0                 # segment drawn in plots/simulate/sweep.png (index)
figure_frame: 10                  # frame of that segment drawn (index)
