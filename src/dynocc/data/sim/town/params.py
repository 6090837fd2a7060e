"""Parameters of the procedural town: :class:`TownParams` and its derived distances.

Road cross-section, from the centreline outwards on each side: ``lanes_per_direction``
travel lanes of ``lane_width_m`` (on the avenues, the middle grid line of each axis where
it does not cross the other avenue: ``avenue_lanes_per_direction`` lanes of
``avenue_lane_width_m`` beyond half a raised median of ``avenue_median_width_m``), a parking strip of ``parking_width_m`` (parked cars stand
there, against the curb), the curb (a step of ``curb_height_min_m`` to ``curb_height_max_m``
in the heightfield, drawn per road side), the sidewalk of ``sidewalk_width_m`` (cross-slope
``sidewalk_cross_slope_min`` to ``..._max``, driveway ramps every ``driveway_spacing_m`` on
average) and then the building line. Where the road falls away it sits up to ``road_fall_m``
lower, the sidewalk at most ``max_sidewalk_rise_m`` above it. Traffic drives on the right.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TownParams:
    """Everything that shapes the static town (hashable, so built towns can be cached).

    Lengths in metres, slopes dimensionless (rise over run), speeds in m/s.
    """

    blocks_x: int = 3
    blocks_y: int = 3
    block_size_m: float = 75.0
    lane_width_m: float = 3.5
    lanes_per_direction: int = 1
    avenue_lanes_per_direction: int = 2
    avenue_median_width_m: float = 1.5
    avenue_lane_width_m: float = 3.2
    parking_width_m: float = 2.3
    sidewalk_width_m: float = 3.0
    curb_height_min_m: float = 0.08
    curb_height_max_m: float = 0.25
    sidewalk_cross_slope_min: float = 0.01
    sidewalk_cross_slope_max: float = 0.03
    driveway_spacing_m: float = 30.0
    road_fall_m: float = 0.12
    max_sidewalk_rise_m: float = 0.3
    heightfield_resolution_m: float = 0.15
    terrain_slope: float = 0.02
    terrain_bump_amplitude_m: float = 0.3
    terrain_bump_wavelength_m: float = 45.0
    curve_radius_m: float = 25.0
    num_dead_ends: int = 2
    dead_end_length_m: float = 45.0
    signal_probability: float = 0.65
    speed_limit_mps: float = 13.9
    max_lateral_accel_mps2: float = 2.0

    @property
    def half_road_width_m(self) -> float:
        """Centreline to curb (travel lanes plus parking strip)."""
        return self.lanes_per_direction * self.lane_width_m + self.parking_width_m

    @property
    def avenue_half_width_m(self) -> float:
        """Centreline to curb of an avenue (half the median, travel lanes, parking strip)."""
        return (
            0.5 * self.avenue_median_width_m
            + self.avenue_lanes_per_direction * self.avenue_lane_width_m
            + self.parking_width_m
        )

    @property
    def stop_setback_m(self) -> float:
        """Junction centre to stop line where only streets meet (the crosswalk between)."""
        return self.half_road_width_m + self.sidewalk_width_m + 1.0

    @property
    def max_stop_setback_m(self) -> float:
        """Junction centre to stop line where an avenue meets the junction."""
        return max(self.half_road_width_m, self.avenue_half_width_m) + self.sidewalk_width_m + 1.0

    @property
    def pedestrian_offset_m(self) -> float:
        """Road centreline to the centre line of pedestrian paths on the sidewalk."""
        return self.half_road_width_m + 0.55 * self.sidewalk_width_m

    @property
    def furniture_offset_m(self) -> float:
        """Road centreline to poles and street trees (the curb side of the sidewalk)."""
        return self.half_road_width_m + 0.3

    @property
    def parking_offset_m(self) -> float:
        """Curb lane centre to parking strip centre, to the right of travel."""
        return 0.5 * self.lane_width_m + 0.5 * self.parking_width_m

    @property
    def dead_end_disc_radius_m(self) -> float:
        """Radius of the paved turning circle at the end of a dead-end stub."""
        return self.half_road_width_m + 5.0

    @property
    def loop_radius_m(self) -> float:
        """Radius of the U-turn path around the centre of a turning circle."""
        return self.half_road_width_m + 0.7

    def validate(self, owner: str = "TownParams") -> None:
        """Raise ``ValueError`` naming the offending field (as ``owner.field``) and value."""
        checks = [
            ("blocks_x", self.blocks_x, 2 <= self.blocks_x <= 6),
            ("blocks_y", self.blocks_y, 2 <= self.blocks_y <= 6),
            ("lanes_per_direction", self.lanes_per_direction, self.lanes_per_direction in (1, 2)),
            (
                "avenue_lanes_per_direction",
                self.avenue_lanes_per_direction,
                self.avenue_lanes_per_direction in (1, 2),
            ),
            (
                "avenue_median_width_m",
                self.avenue_median_width_m,
                self.avenue_median_width_m == 0.0 or 1.0 <= self.avenue_median_width_m <= 4.0,
            ),
            ("lane_width_m", self.lane_width_m, 2.8 <= self.lane_width_m <= 4.5),
            (
                "avenue_lane_width_m",
                self.avenue_lane_width_m,
                2.8 <= self.avenue_lane_width_m <= 4.5,
            ),
            ("parking_width_m", self.parking_width_m, 2.0 <= self.parking_width_m <= 3.0),
            ("sidewalk_width_m", self.sidewalk_width_m, 2.5 <= self.sidewalk_width_m <= 6.0),
            ("curb_height_min_m", self.curb_height_min_m, 0.0 <= self.curb_height_min_m <= 0.3),
            (
                "curb_height_max_m",
                self.curb_height_max_m,
                self.curb_height_min_m <= self.curb_height_max_m <= 0.3,
            ),
            (
                "sidewalk_cross_slope_min",
                self.sidewalk_cross_slope_min,
                0.0 <= self.sidewalk_cross_slope_min <= 0.05,
            ),
            (
                "sidewalk_cross_slope_max",
                self.sidewalk_cross_slope_max,
                self.sidewalk_cross_slope_min <= self.sidewalk_cross_slope_max <= 0.05,
            ),
            (
                "driveway_spacing_m",
                self.driveway_spacing_m,
                5.0 <= self.driveway_spacing_m <= 500.0,
            ),
            ("road_fall_m", self.road_fall_m, 0.0 <= self.road_fall_m <= 0.3),
            (
                "max_sidewalk_rise_m",
                self.max_sidewalk_rise_m,
                self.curb_height_max_m <= self.max_sidewalk_rise_m <= 0.5,
            ),
            (
                "heightfield_resolution_m",
                self.heightfield_resolution_m,
                0.05 <= self.heightfield_resolution_m <= 0.5,
            ),
            ("terrain_slope", self.terrain_slope, 0.0 <= self.terrain_slope <= 0.08),
            (
                "terrain_bump_amplitude_m",
                self.terrain_bump_amplitude_m,
                0.0 <= self.terrain_bump_amplitude_m <= 2.0,
            ),
            (
                "terrain_bump_wavelength_m",
                self.terrain_bump_wavelength_m,
                10.0 <= self.terrain_bump_wavelength_m <= 500.0,
            ),
            ("num_dead_ends", self.num_dead_ends, 0 <= self.num_dead_ends <= 8),
            ("dead_end_length_m", self.dead_end_length_m, 30.0 <= self.dead_end_length_m <= 120.0),
            ("signal_probability", self.signal_probability, 0.0 <= self.signal_probability <= 1.0),
            ("speed_limit_mps", self.speed_limit_mps, 3.0 <= self.speed_limit_mps <= 15.0),
            (
                "max_lateral_accel_mps2",
                self.max_lateral_accel_mps2,
                0.5 <= self.max_lateral_accel_mps2 <= 5.0,
            ),
        ]
        for name, value, ok in checks:
            if not ok:
                raise ValueError(f"{owner}.{name}={value!r} is out of range")
        setback = self.max_stop_setback_m
        min_block = max(setback + self.curve_radius_m, 2.0 * setback) + 20.0
        if not self.block_size_m >= min_block:
            raise ValueError(
                f"{owner}.block_size_m={self.block_size_m!r} is too small "
                f"(needs >= {min_block:.1f} m for this cross-section and curve radius)"
            )
        if not self.curve_radius_m > self.pedestrian_offset_m + 2.0:
            raise ValueError(
                f"{owner}.curve_radius_m={self.curve_radius_m!r} is too small "
                f"(needs > {self.pedestrian_offset_m + 2.0:.1f} m)"
            )
        if self.lanes_per_direction != 1 and self.num_dead_ends:
            raise ValueError(
                f"{owner}.num_dead_ends={self.num_dead_ends!r} needs lanes_per_direction=1"
            )
