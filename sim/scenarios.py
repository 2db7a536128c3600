"""The paper's Section 5 scenarios, by name, with its exact settings.

§5.1 (disturbance rejection): ``b = 1``, ``C = [2, 3, 4, 5, 10]``, ``x(0) = 5``, ``μ = −1``,
``σ = 0.01``, ``α* = 0.1``, ``η = 1``, window 20 / horizon 10, ``a = 0.8`` (stable) or
``a = 1.8`` (unstable); the ``-attack`` variants corrupt sensors 1 and 5 with the zero-mean
Gaussian attack of variance 10. The paper does not say what its "state disturbance injection
every 30 time steps" is; here the state is pushed by ``+5`` (back to the initial offset) at
steps 30, 60, 90, ...

§5.2 (cruise): ``a = 0.95``, ``b = 1``, ``C = [2, 3, 4]``, ``μ = −1``, ``σ = 0.01``,
``x(0) = 5``, set-point 5 until step 49 and 15 from step 50, ``u ∈ [−1, 5]``; the ``-attack``
variant corrupts sensor 3 with the same Gaussian attack.

Sensors are numbered from 1 in the paper and in these docstrings, from 0 in code.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from types import MappingProxyType

from sim.attacks import AttackKind, AttackSpec
from sim.plant import FirstOrderPlant, SensorArray

__all__ = ["SCENARIOS", "SCENARIO_NAMES", "Scenario", "get_scenario"]


@dataclass(frozen=True)
class Scenario:
    """One simulated experiment: plant, sensors, specification, reference, disturbance, attack.

    Attributes:
        name: the scenario's name.
        plant: the plant (unknown to the controller).
        sensors: the whitened sensor array (gains known to the fusion).
        x0: initial state, state units.
        alpha_star: desired convergence rate α* in [0, 1].
        eta: convergence threshold η, (state units)².
        window, horizon: controller window (estimates) and horizon (steps).
        steps: default run length, steps.
        setpoints: ``(step, value)`` pairs: the reference is ``value`` from ``step`` on.
        disturbance_period: a state disturbance every this many steps (None: none).
        disturbance_offset: added to the state at each disturbance, state units.
        attack: the scenario's own attack (kind ``none`` for the clean scenarios).
        attack_sensors: sensors any ``--attack`` override corrupts (0-based).
        warmup: steps excluded from the metrics (start-up excitation and window fill).
        family: the clean scenario this one belongs to (itself for the clean ones).
    """

    name: str
    plant: FirstOrderPlant
    sensors: SensorArray
    x0: float
    alpha_star: float
    eta: float
    window: int
    horizon: int
    steps: int
    setpoints: tuple[tuple[int, float], ...]
    disturbance_period: int | None
    disturbance_offset: float
    attack: AttackSpec
    attack_sensors: tuple[int, ...]
    warmup: int
    family: str

    def setpoint_at(self, k: int) -> float:
        """The reference at step ``k``, state units."""
        value = 0.0
        for start, level in self.setpoints:
            if k >= start:
                value = level
        return value

    def disturbance_at(self, k: int) -> float:
        """State disturbance injected just before step ``k`` (added to ``x(k)``)."""
        period = self.disturbance_period
        if period is None or k == 0 or k % period != 0:
            return 0.0
        return self.disturbance_offset

    def with_attack(self, kind: AttackKind, **params: float | int | None) -> Scenario:
        """This scenario with ``kind`` on its attack sensors (``none`` removes any attack)."""
        sensors = () if kind == "none" else self.attack_sensors
        spec = AttackSpec(kind=kind, sensors=sensors, **params)  # type: ignore[arg-type]
        return replace(self, attack=spec)

    def with_plant(self, **changes: float) -> Scenario:
        """This scenario with plant parameters changed (e.g. ``a=1.8``)."""
        return replace(self, plant=replace(self.plant, **changes))


def _section_5_1(name: str, a: float, attacked: bool) -> Scenario:
    sensors = (0, 4)
    return Scenario(
        name=name,
        plant=FirstOrderPlant(a=a, b=1.0, mu=-1.0, sigma=0.01),
        sensors=SensorArray((2.0, 3.0, 4.0, 5.0, 10.0)),
        x0=5.0,
        alpha_star=0.1,
        eta=1.0,
        window=20,
        horizon=10,
        steps=150,
        setpoints=((0, 0.0),),
        disturbance_period=30,
        disturbance_offset=5.0,
        attack=AttackSpec("gaussian", sensors) if attacked else AttackSpec(),
        attack_sensors=sensors,
        warmup=20,
        family=name.removesuffix("-attack"),
    )


def _section_5_2(name: str, attacked: bool) -> Scenario:
    sensors = (2,)
    return Scenario(
        name=name,
        plant=FirstOrderPlant(a=0.95, b=1.0, mu=-1.0, sigma=0.01, u_min=-1.0, u_max=5.0),
        sensors=SensorArray((2.0, 3.0, 4.0)),
        x0=5.0,
        alpha_star=0.1,
        eta=1.0,
        window=20,
        horizon=10,
        steps=150,
        setpoints=((0, 5.0), (50, 15.0)),
        disturbance_period=None,
        disturbance_offset=0.0,
        attack=AttackSpec("gaussian", sensors) if attacked else AttackSpec(),
        attack_sensors=sensors,
        warmup=20,
        family=name.removesuffix("-attack"),
    )


SCENARIOS: MappingProxyType[str, Scenario] = MappingProxyType(
    {
        s.name: s
        for s in (
            _section_5_1("disturbance-stable", 0.8, attacked=False),
            _section_5_1("disturbance-stable-attack", 0.8, attacked=True),
            _section_5_1("disturbance-unstable", 1.8, attacked=False),
            _section_5_1("disturbance-unstable-attack", 1.8, attacked=True),
            _section_5_2("cruise", attacked=False),
            _section_5_2("cruise-attack", attacked=True),
        )
    }
)
SCENARIO_NAMES: tuple[str, ...] = tuple(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; a ValueError lists the known names otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"scenario: unknown {name!r}, expected one of {SCENARIO_NAMES}") from None
