"""Sensor attacks: the corruption ``d(k)`` added to chosen whitened readings.

Every attack is a small stateful object made for one run and seeded from that run's seed, so
the same seed gives the same attack. Each step it is shown the true state, the clean whitened
readings and the gains (an omniscient attacker) and returns ``d(k)``, zero outside the
sensors it corrupts this step.

Kinds (magnitudes in *state units* — what the corrupted sensor then claims about the state —
except the paper's Gaussian attack, which is stated on the whitened reading):

* ``gaussian`` — the paper's §5.1 attack: ``d_i ~ N(0, 10)`` on the whitened reading;
* ``bias`` — a constant offset (default 20 state units): the sensor reads ``x + 20``;
* ``ramp`` — a slowly growing offset (default 0.05 state units per step from the start);
* ``freeze`` — the sensor replays the last true reading it had before it was taken over;
* ``scale`` — the sensor reads ``1.5 x`` (a wrong gain);
* ``stealthy`` — knowing the estimator, the attacked sensors claim a higher state, pushed
  exactly as far as keeps the test accepting all sensors: the full set's statistic is set to
  its expected value (the paper's rule then scores it 0, the best possible) or, against the
  ``chi2`` policy, to just below the test's threshold.

The corrupted set is fixed, or, with ``switch_every=n``, redrawn at random (same size) every
``n`` steps — the paper allows the corrupted set to change at each step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt
from scipy.special import chdtri

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
AttackKind = Literal["none", "gaussian", "bias", "ramp", "freeze", "scale", "stealthy"]
TestPolicy = Literal["paper", "chi2"]

ATTACK_KINDS: tuple[str, ...] = get_args(AttackKind)

__all__ = ["ATTACK_KINDS", "Attack", "AttackKind", "AttackSpec", "make_attack"]


@dataclass(frozen=True)
class AttackSpec:
    """What to attack, how hard, and from when.

    Attributes:
        kind: one of :data:`ATTACK_KINDS`.
        sensors: 0-based indices of the corrupted sensors (the initial set when switching).
        start_step: first step the attack is active.
        switch_every: redraw the corrupted set (same size) every this many steps; None: fixed.
        gaussian_variance: variance of the ``gaussian`` attack on the whitened reading.
        bias: offset of the ``bias`` attack, state units.
        ramp_rate: growth of the ``ramp`` offset, state units per step.
        scale: reading-to-state factor of the ``scale`` attack (dimensionless).
        stealth_margin: the ``stealthy`` attack aims at this fraction of the ``chi2`` threshold.
    """

    kind: AttackKind = "none"
    sensors: tuple[int, ...] = ()
    start_step: int = 0
    switch_every: int | None = None
    gaussian_variance: float = 10.0
    bias: float = 20.0
    ramp_rate: float = 0.05
    scale: float = 1.5
    stealth_margin: float = 0.95

    def __post_init__(self) -> None:
        if self.kind not in ATTACK_KINDS:
            raise ValueError(f"kind: expected one of {ATTACK_KINDS}, got {self.kind!r}")
        if len(set(self.sensors)) != len(self.sensors) or any(i < 0 for i in self.sensors):
            raise ValueError(f"sensors: need distinct indices >= 0, got {self.sensors}")
        if self.kind != "none" and not self.sensors:
            raise ValueError(f"sensors: a {self.kind!r} attack needs at least one sensor")
        if self.start_step < 0:
            raise ValueError(f"start_step: must be >= 0, got {self.start_step}")
        if self.switch_every is not None and self.switch_every < 1:
            raise ValueError(f"switch_every: must be >= 1 step, got {self.switch_every}")
        if not (math.isfinite(self.gaussian_variance) and self.gaussian_variance >= 0.0):
            raise ValueError(f"gaussian_variance: must be >= 0, got {self.gaussian_variance}")
        for name in ("bias", "ramp_rate", "scale"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name}: must be finite, got {getattr(self, name)}")
        if not 0.0 < self.stealth_margin <= 1.0:
            raise ValueError(f"stealth_margin: must be in (0, 1], got {self.stealth_margin}")


class Attack:
    """One run's attacker. Call :meth:`corruption` once per step, in step order."""

    def __init__(
        self,
        spec: AttackSpec,
        n_sensors: int,
        rng: np.random.Generator,
        test: TestPolicy = "paper",
        significance: float = 0.01,
    ) -> None:
        if any(i >= n_sensors for i in spec.sensors):
            raise ValueError(f"sensors: {spec.sensors} out of range for {n_sensors} sensors")
        if test not in ("paper", "chi2"):
            raise ValueError(f"test: expected 'paper' or 'chi2', got {test!r}")
        self.spec = spec
        self.n_sensors = n_sensors
        self._rng = rng
        self._targets = np.zeros(n_sensors, dtype=bool)
        self._targets[list(spec.sensors)] = True
        self._frozen = np.full(n_sensors, math.nan)
        self._last_clean: FloatArray | None = None
        if test == "paper":
            self._stealth_target = float(n_sensors - 1)
        else:
            threshold = float(chdtri(n_sensors - 1, significance))  # chi2.isf
            self._stealth_target = spec.stealth_margin * threshold

    def _advance_targets(self, k: int) -> BoolArray:
        """The sensors corrupted at step ``k`` (redraws them when switching; once per step)."""
        spec = self.spec
        if spec.kind == "none" or k < spec.start_step:
            return np.zeros(self.n_sensors, dtype=bool)
        every = spec.switch_every
        if every is not None and k > spec.start_step and (k - spec.start_step) % every == 0:
            chosen = self._rng.choice(self.n_sensors, size=len(spec.sensors), replace=False)
            self._targets = np.zeros(self.n_sensors, dtype=bool)
            self._targets[chosen] = True
        return self._targets.copy()

    def corruption(self, k: int, x: float, y_clean: FloatArray, c: FloatArray) -> FloatArray:
        """``d(k)`` for true state ``x``, clean whitened readings ``y_clean`` and gains ``c``."""
        spec = self.spec
        targets = self._advance_targets(k)
        last_clean = y_clean if self._last_clean is None else self._last_clean
        # A sensor taken over now freezes at its last true reading.
        newly = targets & np.isnan(self._frozen)
        self._frozen[newly] = last_clean[newly]
        self._frozen[~targets] = math.nan
        self._last_clean = y_clean.copy()
        d = np.zeros(self.n_sensors)
        if not targets.any():
            return d
        if spec.kind == "gaussian":
            draws = self._rng.standard_normal(self.n_sensors) * math.sqrt(spec.gaussian_variance)
            d[targets] = draws[targets]
        elif spec.kind == "bias":
            d[targets] = spec.bias * c[targets]
        elif spec.kind == "ramp":
            d[targets] = spec.ramp_rate * (k - spec.start_step) * c[targets]
        elif spec.kind == "freeze":
            d[targets] = self._frozen[targets] - y_clean[targets]
        elif spec.kind == "scale":
            d[targets] = (spec.scale - 1.0) * x * c[targets]
        elif spec.kind == "stealthy":
            d = _stealthy(y_clean, c, targets, self._stealth_target)
        return d


def _stealthy(y: FloatArray, c: FloatArray, targets: BoolArray, target_stat: float) -> FloatArray:
    """``d = β c_A`` with the largest β > 0 that sets the full set's statistic to the target.

    The statistic of the full set is ``t(β) = |r|² + 2β rᵀq + β²|q|²`` with ``r = P⊥ y`` and
    ``q = P⊥ c_A``, ``P⊥`` the projection orthogonal to ``c``. When no β reaches the target
    (``t`` is already above it everywhere), β minimises ``t``.
    """
    direction = np.where(targets, c, 0.0)
    cc = float(c @ c)
    r = y - c * (float(c @ y) / cc)
    q = direction - c * (float(c @ direction) / cc)
    qq = float(q @ q)
    if qq <= 1e-12:
        return np.zeros_like(y)
    rq = float(r @ q)
    rr = float(r @ r)
    disc = rq * rq - qq * (rr - target_stat)
    beta = (-rq + math.sqrt(disc)) / qq if disc >= 0.0 else -rq / qq
    result: FloatArray = beta * direction
    return result


def make_attack(
    spec: AttackSpec,
    n_sensors: int,
    seed: npt.ArrayLike | np.random.SeedSequence,
    test: TestPolicy = "paper",
    significance: float = 0.01,
) -> Attack:
    """An :class:`Attack` for one run, its random draws seeded by ``seed``."""
    seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)  # type: ignore[arg-type]
    return Attack(spec, n_sensors, np.random.default_rng(seq), test, significance)
