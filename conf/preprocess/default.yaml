# The `preprocess` stage: ground removal, the occupancy representations (SGM, RGM, eOGM,
# dynamic masks) of every frame, and the train / val / test split of the segments.
out_dir: ${paths.grids}           # the grid store
num_workers: 2                    # processes, one segment each
ground_method: mrf                # mrf | rings (the predecessors' rule, for comparison)
free_space: all_returns           # rays that free SGM cells: all_returns | nonground_returns | border_rays (the predecessors')
rgm_offsets: [1, 2, 5]            # residual (RGM) offsets stored, frames
rgm_tolerance_cells: 1            # a class 'changes' only if absent within this many cells (0: the paper)
alpha: 0.9                        # information aging of the evidential filter, per frame, in (0, 1]
occupied_mass: 0.95               # evidential mass of an occupied SGM cell, in (0, 1]
free_mass: 0.95                   # evidential mass of a free SGM cell, in (0, 1]
dynamic_source: auto              # auto (per-point moving labels where a source has them, else boxes) | moving | boxes
dynamic_vehicle_mps: 1.3888888888888888   # a vehicle faster than this is dynamic, m/s (5 km/h; the simulator's moving flags read it)
dynamic_other_mps: 0.8333333333333334     # anything else faster than this is dynamic, m/s (3 km/h)
box_enlarge_m: 0.4                # boxes grow by this on every side before they label cells, metres
split_ratios: {train: 0.6, val: 0.1, test: 0.3}   # shares of the segments per split
figure_frame: 30                  # frame drawn in plots/preprocess/ (index)
