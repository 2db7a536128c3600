"""Honest sensors as they are on a real car, made comparable before fusion (issue 15).

The fusion (:mod:`rpic_can.fusion`) treats every disagreement beyond a sensor's noise as a
corruption. Honest wheel and GNSS speeds disagree all the time, so each speed is first brought
to the same quantity — the speed of the centre of the rear axle, now — and each sensor's noise
model is widened by what an honest sensor of its kind can be off by:

* **Cornering.** In a turn at yaw rate ``ω`` (rad/s, positive left, the YAW_RATE frame) a rigid
  car's rear wheel at lateral offset ``y`` (left ``+track/2``) moves at ``v − ω y`` and a front
  wheel at ``√((v − ω y)² + (ω L)²)`` (``L`` the wheelbase). :func:`centre_speed_mps` inverts
  that. Without a valid yaw rate the wheels are used as they are.
* **Wheel slip and tyre radius.** Under driving torque ``T > 0`` (the applied-torque frame) a
  driven wheel turns faster than the road by ``k · T/1000`` (share 1 on a driven axle of two
  wheels, ½ each when all four drive) while the other axle rolls free; braking torque acts on
  all four wheels, ½ each, and they turn slow (:func:`slip_share`). A tyre ``e`` larger than
  nominal reads ``1/(1+e)`` slow. So each wheel reads ``s (1 + k x) v`` with ``x`` its
  slipping torque (kN·m); :class:`WheelCalibration` fits them by least squares, forgetting
  over ``fit_time_s``, only on driving ticks on which that wheel is trusted, at least three
  wheels are valid and the car is above ``min_speed_mps`` (under braking no wheel rolls free),
  against the fused speed. ``k`` is fitted only once ``x`` has varied, and bounded to
  ``[0, slip_per_knm]``.
  ``s`` moves toward the fit by at most ``calibration_rate_per_min`` of the time driven (the
  allowance of ticks that learn nothing carries over, up to ``RATE_CARRY_S`` of it; ``k``,
  per kN·m, by at most ``SLIP_RATE_FACTOR`` times the rate per tick) and stays within
  ``1 ± calibration_range``. Nothing is learnt while the car accelerates or brakes harder
  than ``MAX_FIT_ACCEL_MPS2`` (the fused speed lags then).
  Under braking a driven wheel uses its own ``k`` and a free-rolling wheel the *smallest*
  driven wheel's, so a lying wheel bends only its own reading. (One shared fit let a biased
  wheel raise ``k`` for every wheel: +1.3 m/s of fused error while a van braked. Widening the
  driven wheels' noise by a slip bound instead of learning it was worse too: with the paper's
  goodness-of-fit rule a subset of widened sensors and the GNSS "fits" better than the two
  precise free-rolling wheels, and the fusion followed the GNSS's lag, 0.5 m/s while braking
  at 3 m/s².)
* **Honest tolerance.** Until a wheel's error is learnt, its standard deviation is widened by
  its measured relative disagreement with the fused speed (a slow mean of error² − noise² over
  ``disagreement_time_s``, shrinking ``SHRINK_FACTOR`` times faster than it grows, so that a
  learnt tyre is not left widened) times the speed, capped at ``tyre_tolerance``: a wheel that is
  honestly off by up to that much is kept, with a weight that shrinks as it is off.
* **GNSS latency.** A GNSS speed describes the car ``gnss_latency_s`` ago (the receiver's
  datasheet figure): it is carried forward by that latency times the car's measured
  acceleration (by the caller, with the late-frame compensation).

The security trade-off (docs/fusion.md): a liar can widen its own tolerance to at most
``tyre_tolerance`` of the speed, and only over ``disagreement_time_s``; a larger lie stays a
lie. The calibration divides a lie it has absorbed back out of that wheel's reading, so a single
calibrated-in lie does not move the fused speed; several liars that ramp together can pull the
honest wheels' scales at most ``calibration_range`` away.

Pure and clock-free: every function takes its time step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator

from rpic_can.section import Section, names_a_file

__all__ = [
    "WHEEL_POSITIONS",
    "CompensationConfig",
    "WheelCalibration",
    "WheelPosition",
    "centre_speed_mps",
    "slip_share",
]


@dataclass(frozen=True)
class WheelPosition:
    """Where a wheel sits: ``front`` axle or rear, ``left`` side or right."""

    front: bool
    left: bool


WHEEL_POSITIONS: dict[str, WheelPosition] = {
    "FL": WheelPosition(front=True, left=True),
    "FR": WheelPosition(front=True, left=False),
    "RL": WheelPosition(front=False, left=True),
    "RR": WheelPosition(front=False, left=False),
}
"""The four wheel-speed sensors by name."""


class CompensationConfig(Section):
    """The ``[compensation]`` table: the car's geometry and the honest-sensor tolerances
    (``enabled = false``: every speed goes to the fusion as it is received)."""

    enabled: bool = True
    track_width_m: float = Field(1.6, gt=0.5, le=3.0, description="distance between wheels, m")
    wheelbase_m: float = Field(2.7, gt=1.0, le=6.0, description="front to rear axle, m")
    driven_axle: Literal["front", "rear", "all"] = "front"
    slip_per_knm: float = Field(
        0.03, ge=0, le=0.2, description="largest slip ratio per kN·m of wheel torque learnt"
    )
    fit_time_s: float = Field(60.0, gt=0, description="memory of the scale and slip fit, s")
    gnss_latency_s: float = Field(
        0.0, ge=0, le=1.0, description="age of the GNSS speed when its frame is sent, s"
    )
    tyre_tolerance: float = Field(
        0.02, ge=0, le=0.05, description="largest honest relative wheel error kept"
    )
    calibration_range: float = Field(
        0.03, ge=0, le=0.1, description="a wheel's scale stays within 1 ± this"
    )
    calibration_rate_per_min: float = Field(
        0.02, ge=0, le=0.1, description="fastest change of a wheel's scale, per minute"
    )
    disagreement_time_s: float = Field(
        30.0, gt=0, description="time constant of a wheel's measured disagreement, s"
    )
    min_speed_mps: float = Field(
        5.0, ge=0, description="below this speed nothing is learnt (quantisation, creep), m/s"
    )
    state_path: Path | None = Field(
        None,
        strict=False,
        description="the learnt scales and slips are read from here at start and written here "
        "every state_save_s and at stop (the unit's StateDirectory); None: not kept",
    )
    state_save_s: float = Field(60.0, gt=0, description="how often the learnt state is saved, s")

    _a_file = field_validator("state_path", mode="before")(names_a_file)


def centre_speed_mps(
    position: WheelPosition,
    wheel_speed_mps: float,
    yaw_rate_rps: float,
    track_width_m: float,
    wheelbase_m: float,
) -> float:
    """The speed of the centre of the rear axle from one wheel's speed in a turn.

    Inverts the rigid-body kinematics of the module docstring. A front wheel slower than its
    own lateral component (a reading the geometry cannot explain) maps to that component's
    floor, 0 before the offset.
    """
    if yaw_rate_rps == 0.0:
        return wheel_speed_mps
    offset = (0.5 if position.left else -0.5) * track_width_m * yaw_rate_rps
    along = wheel_speed_mps
    if position.front:
        lateral = yaw_rate_rps * wheelbase_m
        along = math.sqrt(max(wheel_speed_mps * wheel_speed_mps - lateral * lateral, 0.0))
    return along + offset


def slip_share(position: WheelPosition, config: CompensationConfig, torque_nm: float) -> float:
    """The share of the wheel torque ``torque_nm`` (N·m) that makes this wheel slip: driving
    (> 0), 1 on a driven axle of two wheels, ½ each when all four drive, 0 on the free-rolling
    axle; braking (< 0), ½ on every wheel."""
    if torque_nm < 0.0 or config.driven_axle == "all":
        return 0.5
    return 1.0 if (config.driven_axle == "front") == position.front else 0.0


class WheelCalibration:
    """Per-wheel scale factors, honest tolerances and the slip fit; see the module docstring.

    Args:
        config: the ``[compensation]`` settings.
        wheels: the wheel names (keys of :data:`WHEEL_POSITIONS`), in the order of
            :meth:`update`'s sequences.
    """

    SLIP_MIN_KNM = 0.1
    """Spread of the slipping torque (std, kN·m) the fit needs before it says anything about
    slip."""

    MAX_FIT_ACCEL_MPS2 = 1.5
    """Above this |acceleration| the fit learns nothing, m/s² (see :meth:`update`)."""

    SLIP_RATE_FACTOR = 5.0
    """The slip coefficient's rate bound (per kN·m) as a multiple of the scale's."""

    SHRINK_FACTOR = 3.0
    """A wheel's measured disagreement shrinks this many times faster than it grows (over
    ``disagreement_time_s`` / this): a tyre the calibration has learnt is not left widened
    for a minute (widened, the paper's rule trusted it on 50 % of ticks instead of 70 %),
    while a liar still widens its own tolerance only over ``disagreement_time_s``."""

    RATE_CARRY_S = 30.0
    """The scale's rate bound holds over time driven, not over the ticks that learn: the
    allowance of a tick on which a wheel learns nothing (accelerating, braking, not trusted)
    carries over, up to this many seconds of it (s)."""

    def __init__(self, config: CompensationConfig, wheels: tuple[str, ...]) -> None:
        unknown = [w for w in wheels if w not in WHEEL_POSITIONS]
        if unknown:
            raise ValueError(f"wheels: {unknown} are not wheels ({sorted(WHEEL_POSITIONS)})")
        self.config = config
        self.wheels = wheels
        self.positions = [WHEEL_POSITIONS[w] for w in wheels]
        # What the configuration fixes per wheel, once: its slip share when driving, and
        # whether it is driven (the free wheels take the driven ones' slip when braking).
        self._drive_share = [slip_share(p, config, 1.0) for p in self.positions]
        self._is_driven = [share > 0.0 for share in self._drive_share]
        self.reset()

    def reset(self) -> None:
        """Forget every scale, disagreement and the slip fit (as at start)."""
        n = len(self.wheels)
        self.scales = [1.0] * n
        self.slip_per_knm = [0.0] * n
        self.learnt_s = [0.0] * n
        self._disagreement_sq = [0.0] * n
        # Unused rate allowance of each scale (relative), at most RATE_CARRY_S of it.
        self._allowance = [0.0] * n
        # Forgetting sums of the fit ratio = s (1 + k x): weight, x, ratio, x², x·ratio.
        self._sums = [[0.0] * 5 for _ in range(n)]

    STATE_VERSION = 1

    def state(self) -> dict[str, Any]:
        """What has been learnt, as a JSON-ready document (:meth:`restore` reads it back)."""
        return {
            "version": self.STATE_VERSION,
            "wheels": list(self.wheels),
            "scales": list(self.scales),
            "slip_per_knm": list(self.slip_per_knm),
            "disagreement_sq": list(self._disagreement_sq),
            "learnt_s": list(self.learnt_s),
        }

    def restore(self, state: Mapping[str, Any]) -> None:
        """Continue from a :meth:`state` document (of an earlier run of this car).

        The fit's memory starts empty: the restored scales and slips are where it starts.
        Values are clipped to this configuration's bounds (a narrower ``calibration_range``
        than the one they were learnt under holds).

        Raises:
            ValueError: naming the field: not a document of this version, other wheels, or
                values that are not finite numbers (nothing is changed then).
        """
        c = self.config
        if not isinstance(state, Mapping):
            raise ValueError(
                f"calibration state: expected a JSON object, got {type(state).__name__}"
            )
        if state.get("version") != self.STATE_VERSION:
            raise ValueError(
                f"version: expected {self.STATE_VERSION}, got {state.get('version')!r}"
            )
        if list(state.get("wheels", ())) != list(self.wheels):
            raise ValueError(
                f"wheels: the state is for {state.get('wheels')!r}, "
                f"this car has {list(self.wheels)}"
            )
        n = len(self.wheels)
        values: dict[str, list[float]] = {}
        for name in ("scales", "slip_per_knm", "disagreement_sq", "learnt_s"):
            raw = state.get(name)
            if not isinstance(raw, list) or len(raw) != n:
                raise ValueError(f"{name}: expected a list of {n} numbers, got {raw!r:.60}")
            for v in raw:
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise ValueError(f"{name}: expected finite numbers, got {v!r}")
            values[name] = [float(v) for v in raw]
        low, high = 1.0 - c.calibration_range, 1.0 + c.calibration_range
        self.reset()
        self.scales = [min(max(v, low), high) for v in values["scales"]]
        self.slip_per_knm = [min(max(v, 0.0), c.slip_per_knm) for v in values["slip_per_knm"]]
        self._disagreement_sq = [
            min(max(v, 0.0), c.tyre_tolerance**2) for v in values["disagreement_sq"]
        ]
        self.learnt_s = [max(v, 0.0) for v in values["learnt_s"]]

    def tolerance(self, index: int) -> float:
        """Wheel ``index``'s honest relative error allowance now (0 .. ``tyre_tolerance``)."""
        return min(math.sqrt(max(self._disagreement_sq[index], 0.0)), self.config.tyre_tolerance)

    def corrections(self, torque_nm: float) -> list[float]:
        """The factor each wheel's centre speed is divided by, in :attr:`wheels` order: its
        scale times its slip ``1 + k · share · T/1000`` (``T`` the applied wheel torque, N·m;
        0 if unknown)."""
        scales, slips = self.scales, self.slip_per_knm
        if torque_nm >= 0.0:
            shares = self._drive_share
        else:  # braking: ½ on every wheel, the free ones with the driven ones' smallest slip
            shares = [0.5] * len(scales)
            driven = [k for k, d in zip(slips, self._is_driven, strict=True) if d]
            braking_k = min(driven, default=0.0)
            slips = [k if d else braking_k for k, d in zip(slips, self._is_driven, strict=True)]
        return [
            scale * (1.0 + k * share * torque_nm / 1000.0)
            for scale, k, share in zip(scales, slips, shares, strict=True)
        ]

    def update(
        self,
        speeds_mps: list[float],
        noise_std_mps: list[float],
        fused_mps: float,
        trusted: list[bool],
        torque_nm: float,
        dt_s: float,
        accel_mps2: float = 0.0,
    ) -> None:
        """Learn from one tick.

        Args:
            speeds_mps: each wheel's centre speed before its correction (NaN: not valid).
            noise_std_mps: each wheel's own noise (1 σ), m/s; removed from the disagreement.
            fused_mps: the fused speed this tick (NaN: none; nothing is learnt).
            trusted: the fusion trusted that wheel this tick.
            torque_nm: the applied wheel torque, N·m (0 when not known).
            dt_s: the tick, s (> 0).
            accel_mps2: the car's measured acceleration, m/s²: above ``MAX_FIT_ACCEL_MPS2``
                the fit learns nothing (the fused speed lagged the car there when this was
                measured; why the gate sits where it does: docs/fusion.md).
        """
        c = self.config
        if not (math.isfinite(fused_mps) and fused_mps >= max(c.min_speed_mps, 1e-3)):
            return
        share_m = min(1.0, dt_s / c.disagreement_time_s)
        share_down = min(1.0, self.SHRINK_FACTOR * share_m)
        keep = 1.0 - min(1.0, dt_s / c.fit_time_s)
        rate_step = c.calibration_rate_per_min / 60.0 * dt_s
        carry = c.calibration_rate_per_min / 60.0 * self.RATE_CARRY_S
        valid = sum(1 for speed in speeds_mps if math.isfinite(speed))
        corrections = self.corrections(torque_nm)  # before any wheel's fit moves its own
        steady = abs(accel_mps2) <= self.MAX_FIT_ACCEL_MPS2
        for i, speed in enumerate(speeds_mps):
            if not math.isfinite(speed):
                continue
            self._allowance[i] = min(self._allowance[i] + rate_step, carry)
            error = speed / (corrections[i] * fused_mps) - 1.0
            noise = noise_std_mps[i] / fused_mps
            # The mean of (error² − noise²): an honest wheel's mean is ≈ 0 (clipping each
            # term at 0 first would leave 0.48 noise² and widen every honest wheel by 22 %).
            excess = error * error - noise * noise
            d = self._disagreement_sq[i]
            share = share_m if excess > d else share_down
            self._disagreement_sq[i] = d + share * (excess - d)
            if trusted[i] and torque_nm >= 0.0 and valid >= 3 and steady:
                x = self._drive_share[i] * torque_nm / 1000.0
                self._fit(i, x, speed / fused_mps, keep, rate_step)
                self.learnt_s[i] += dt_s

    def _fit(self, i: int, x: float, ratio: float, keep: float, rate_step: float) -> None:
        """One trusted driving tick of wheel ``i``: ``ratio = s (1 + k x)`` (its ratio to the
        fused speed) by least squares with forgetting (``x`` its slipping torque, kN·m); the
        slope ``s k`` only where ``x`` has varied by more than :attr:`SLIP_MIN_KNM`; ``s``
        and ``k`` move toward the fit within their rate bounds."""
        c = self.config
        sums = self._sums[i]
        for j, value in enumerate((1.0, x, ratio, x * x, x * ratio)):
            sums[j] = keep * sums[j] + value
        w, sx, sy, sxx, sxy = sums
        det = w * sxx - sx * sx
        varied = det > (w * self.SLIP_MIN_KNM) ** 2
        slope = self.scales[i] * self.slip_per_knm[i]  # s·k, held unless x has varied
        if varied:
            slope = (w * sxy - sx * sy) / det
        intercept = (sy - slope * sx) / w
        allowance = self._allowance[i]
        step = min(max(intercept - self.scales[i], -allowance), allowance)
        low, high = 1.0 - c.calibration_range, 1.0 + c.calibration_range
        before = self.scales[i]
        self.scales[i] = min(max(before + step, low), high)
        self._allowance[i] = allowance - abs(self.scales[i] - before)
        if varied:
            # Rate-bounded too: SLIP_RATE_FACTOR × the scale's rate, per kN·m (the slip is a
            # smaller correction than a tyre at ordinary torques, and changes with the road).
            k = self.slip_per_knm[i]
            target = min(max(slope / self.scales[i], 0.0), c.slip_per_knm)
            k_step = self.SLIP_RATE_FACTOR * rate_step
            self.slip_per_knm[i] = k + min(max(target - k, -k_step), k_step)
