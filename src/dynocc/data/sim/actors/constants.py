"""Tuning constants of the traffic model and the ego vehicle's dimensions.

Metres, seconds, m/s and m/s^2.
"""

from dynocc.grids import EGO_FOOTPRINT_X_M, EGO_FOOTPRINT_Y_M

MAX_BRAKE_MPS2 = 7.0
HARD_SPEED_LIMIT_MPS = 15.0
ROUTE_HORIZON_M = 110.0
LEADER_HORIZON_M = 90.0
STOP_HORIZON_M = 90.0
GAP_ACCEPTANCE_S = 6.5
PATIENCE_S = 8.0  # a queue head waiting this long at its line takes the right of way
CYCLIST_OFFSET_M = 0.9
PULL_OUT_LENGTH_M = 11.0
PARK_RAMP_M = 12.0
TRACKING_POINT = 0.75  # fraction of the wheelbase ahead of the rear axle kept on the lane

# Ego vehicle: the project's ego footprint (dynocc.grids), in its own frame.
EGO_REAR_OVERHANG_M = -EGO_FOOTPRINT_X_M[0]
EGO_LENGTH_M = EGO_FOOTPRINT_X_M[1] - EGO_FOOTPRINT_X_M[0]
EGO_WIDTH_M = EGO_FOOTPRINT_Y_M[1] - EGO_FOOTPRINT_Y_M[0]
EGO_HEIGHT_M = 1.78
EGO_WHEELBASE_M = 3.0
EGO_TRACK_M = 1.7
