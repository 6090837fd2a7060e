"""The sensor model: :class:`LidarConfig` (intrinsics, noise) and its beam layout.

Angles in degrees in the config, radians in the derived arrays; lengths in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Width of the "waymo" beam warping: the beam spacing far from the horizon is about
# cosh(_WAYMO_WARP * fraction_of_fov_away) times the spacing at the horizon.
_WAYMO_WARP = 2.0

_BEAM_SPACINGS = ("waymo", "uniform")


@dataclass
class LidarConfig:
    """Intrinsics and noise model of a spinning LiDAR (defaults: Waymo's top LiDAR).

    Attributes:
        num_beams: number of lasers (rows of the range image).
        inclination_min_deg, inclination_max_deg: inclination of the lowest and highest
            beam above the sensor's xy plane, degrees.
        beam_spacing: ``"waymo"`` (beams denser near the horizon, by a smooth sinh warping
            of a uniform spacing) or ``"uniform"``.
        azimuth_steps: firings per revolution (columns of the range image).
        max_range_m: returns farther than this are dropped, metres.
        min_range_m: returns nearer than this are dropped, metres.
        range_noise_std_m: standard deviation of the Gaussian range noise, metres.
        dropout_prob: probability that a ray with a return loses it, independently per ray.
        mount_xyz_m: sensor origin in the vehicle frame, metres.
        rate_hz: revolutions per second (sweep period ``1 / rate_hz``).
    """

    num_beams: int = 64
    inclination_min_deg: float = -17.6
    inclination_max_deg: float = 2.4
    beam_spacing: str = "waymo"
    azimuth_steps: int = 2650
    max_range_m: float = 75.0
    min_range_m: float = 0.5
    range_noise_std_m: float = 0.02
    dropout_prob: float = 0.03
    mount_xyz_m: tuple = (1.43, 0.0, 2.18)
    rate_hz: float = 10.0

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field that is out of range."""

        def fail(name: str, requirement: str) -> None:
            raise ValueError(f"{name} must be {requirement}, got {getattr(self, name)!r}")

        for name in ("num_beams", "azimuth_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                fail(name, "an integer")
            if value <= 0:
                fail(name, "> 0")
        for name in (
            "inclination_min_deg",
            "inclination_max_deg",
            "max_range_m",
            "min_range_m",
            "range_noise_std_m",
            "dropout_prob",
            "rate_hz",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                fail(name, "a number")
            if not math.isfinite(value):
                fail(name, "finite")
        for name in ("inclination_min_deg", "inclination_max_deg"):
            if not -90.0 < getattr(self, name) < 90.0:
                fail(name, "strictly between -90 and 90 degrees")
        if self.inclination_min_deg >= self.inclination_max_deg:
            raise ValueError(
                f"inclination_min_deg must be < inclination_max_deg, got "
                f"{self.inclination_min_deg!r} >= {self.inclination_max_deg!r}"
            )
        if self.beam_spacing not in _BEAM_SPACINGS:
            fail("beam_spacing", f"one of {_BEAM_SPACINGS}")
        if self.max_range_m <= 0:
            fail("max_range_m", "> 0")
        if self.min_range_m < 0:
            fail("min_range_m", ">= 0")
        if self.min_range_m >= self.max_range_m:
            raise ValueError(
                f"min_range_m must be < max_range_m, got {self.min_range_m!r} >= "
                f"{self.max_range_m!r}"
            )
        if self.range_noise_std_m < 0:
            fail("range_noise_std_m", ">= 0")
        if not 0.0 <= self.dropout_prob < 1.0:
            fail("dropout_prob", "in [0, 1)")
        if self.rate_hz <= 0:
            fail("rate_hz", "> 0")
        try:
            mount = np.asarray(self.mount_xyz_m, dtype=np.float64)
        except (TypeError, ValueError):
            fail("mount_xyz_m", "three finite numbers")
        if mount.shape != (3,) or not np.all(np.isfinite(mount)):
            fail("mount_xyz_m", "three finite numbers")

    def beam_inclinations_rad(self) -> np.ndarray:
        """``(num_beams,)`` float64 beam inclinations, radians, strictly ascending."""
        low = math.radians(self.inclination_min_deg)
        high = math.radians(self.inclination_max_deg)
        n = int(self.num_beams)
        if n == 1:
            return np.array([0.5 * (low + high)])
        u = np.linspace(0.0, 1.0, n)
        if self.beam_spacing == "uniform":
            inclinations = low + (high - low) * u
        else:
            inclinations = _horizon_dense_warp(u, low, high, _WAYMO_WARP)
        inclinations[0], inclinations[-1] = low, high
        return inclinations

    def column_azimuths_rad(self) -> np.ndarray:
        """``(azimuth_steps,)`` float64 column azimuths in ``[-pi, pi)``, radians, ascending."""
        w = int(self.azimuth_steps)
        return -np.pi + 2.0 * np.pi * (np.arange(w) + 0.5) / w


def _horizon_dense_warp(u: np.ndarray, low: float, high: float, k: float) -> np.ndarray:
    """Map uniform ``u`` in [0, 1] to inclinations in [low, high], densest at 0 rad.

    ``theta(u) = horizon + A sinh(k (u - u0))``: the derivative is smallest at ``u0`` where
    the beam crosses the horizon. ``u0`` and ``A`` are chosen so that the ends map to
    ``low`` and ``high``; if the horizon is outside the field of view the densest end is the
    one nearest to it.
    """
    if low >= 0.0:
        return low + (high - low) * np.sinh(k * u) / np.sinh(k)
    if high <= 0.0:
        return high - (high - low) * np.sinh(k * (1.0 - u)) / np.sinh(k)
    # Solve sinh(k (1 - u0)) / sinh(k u0) = high / -low for u0 in (0, 1) (monotone).
    target = high / -low
    lo, hi = 1e-12, 1.0 - 1e-12
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if math.sinh(k * (1.0 - mid)) / math.sinh(k * mid) > target:
            lo = mid
        else:
            hi = mid
    u0 = 0.5 * (lo + hi)
    amplitude = high / math.sinh(k * (1.0 - u0))
    return amplitude * np.sinh(k * (u - u0))
