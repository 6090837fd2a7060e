"""Online use: dynocc as a streaming occupancy forecaster (:mod:`.stream`, with its sweep
checks in :mod:`.sweep_checks`, its networks in :mod:`.prediction` and :mod:`.backends`, its
output in :mod:`.records`), a replay of recorded segments through it (:mod:`.replay`) and a
live viewer (:mod:`.viewer`)."""

from dynocc.runtime.records import PERIOD_US, STEPS, ForecastRecord, StreamFlags
from dynocc.runtime.stream import StreamingForecaster

__all__ = ["PERIOD_US", "STEPS", "ForecastRecord", "StreamFlags", "StreamingForecaster"]
