"""Online use: dynocc as a streaming occupancy forecaster (see :mod:`.forecaster`), a replay
of recorded segments through it (:mod:`.replay`) and a live viewer (:mod:`.viewer`)."""

from dynocc.runtime.forecaster import (
    PERIOD_US,
    STEPS,
    ForecastRecord,
    StreamFlags,
    StreamingForecaster,
)

__all__ = ["PERIOD_US", "STEPS", "ForecastRecord", "StreamFlags", "StreamingForecaster"]
