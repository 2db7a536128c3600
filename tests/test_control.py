"""Proposition 2: the time-domain controller, the paper's DFT form as oracle, and the guards."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rpic_can.control import (
    ControlStatus,
    ParameterInvariantController,
    design_inputs,
    desired_trajectory,
    fit_inverse_model,
)


def dft_future_inputs(s: np.ndarray, u_past: np.ndarray) -> np.ndarray:
    """The paper's eq. (5)–(6), literally: normalised DFT V, diagonal A, H = [AVs, Vs, ΣV_n, V_0].

    ``s`` holds the ``κ − k0 + 1`` desired states (past estimates, then the designed future);
    ``u_past`` the ``k − k0`` past inputs. Returns ``u(k..κ−1)`` = −G u_past.
    """
    size = s.size
    n = np.arange(size)
    lam = np.exp(2j * np.pi * n / size)
    v = np.power.outer(lam, n).T / np.sqrt(size)  # column n: λ(n)^0..λ(n)^{N−1} / √N
    a_diag = np.diag(lam)
    vs = v @ s
    h = np.column_stack((a_diag @ vs, vs, v.sum(axis=1), v[:, 0]))
    q, _ = np.linalg.qr(h)
    p_perp = np.eye(size) - q @ q.conj().T
    p = u_past.size
    v_past = v[:, 1 : p + 1]
    v_future = v[:, p + 1 : size]
    g = np.linalg.solve(v_future.conj().T @ p_perp @ v_future, v_future.conj().T @ p_perp @ v_past)
    future = -g @ u_past
    assert np.max(np.abs(future.imag)) < 1e-8 * max(1.0, np.max(np.abs(future.real)))
    return np.asarray(future.real)


@pytest.mark.parametrize("seed", range(200))
def test_time_domain_form_equals_the_papers_dft_form(seed: int) -> None:
    rng = np.random.default_rng(seed)
    past, horizon = 19, 10  # the paper: 20 measurements / 19 inputs, 10-step horizon
    # Plants that keep a 20-sample window within a few orders of magnitude (|a| ≤ 1.2).
    a, b, mu = rng.uniform(-1.2, 1.2), rng.uniform(0.3, 3) * rng.choice([-1, 1]), rng.uniform(-2, 2)
    u = rng.normal(0, 2, past)
    x = np.empty(past + 1)
    x[0] = rng.uniform(-10, 10)
    for i in range(past):
        x[i + 1] = a * x[i] + b * u[i] + mu + rng.normal(0, 0.3)
    x_hat = x + rng.normal(0, 0.2, x.size)  # noisy windows: θ does not fit exactly
    alpha, r = rng.uniform(0, 1), rng.uniform(-5, 5)
    desired = desired_trajectory(x_hat[-1], alpha, np.full(horizon + 1, r))
    ours = design_inputs(x_hat, u, desired)
    s = np.concatenate((x_hat[:-1], desired))
    oracle = dft_future_inputs(s, u)
    np.testing.assert_allclose(ours, oracle, rtol=1e-9, atol=1e-9 * np.max(np.abs(oracle)))


def run_noise_free(
    a: float,
    b: float,
    mu: float,
    alphas: np.ndarray,
    reference: np.ndarray,
    x0: float,
    u_min: float = -math.inf,
    u_max: float = math.inf,
    identification: str = "inverse",
) -> tuple[np.ndarray, np.ndarray, ParameterInvariantController]:
    controller = ParameterInvariantController(
        window=20,
        horizon=10,
        u_min=u_min,
        u_max=u_max,
        identification=identification,  # type: ignore[arg-type]
    )
    x = np.empty(alphas.size + 1)
    u = np.empty(alphas.size)
    x[0] = x0
    for k, alpha in enumerate(alphas):
        u[k] = controller.step(x[k], float(alpha), float(reference[k]))
        x[k + 1] = a * x[k] + b * u[k] + mu
    return x, u, controller


@pytest.mark.parametrize("identification", ["inverse", "forward"])
@pytest.mark.parametrize("seed", range(100))
def test_noise_free_plant_contracts_by_alpha_once_the_window_is_full(
    seed: int, identification: str
) -> None:
    rng = np.random.default_rng(1000 + seed)
    a = rng.uniform(-2, 2)  # stable and unstable, unknown to the controller
    b = rng.uniform(0.2, 3) * rng.choice([-1, 1])
    mu = rng.uniform(-2, 2)
    steps = 60
    constant_alpha = seed % 2 == 0
    alphas = np.full(steps, rng.uniform(0, 0.9)) if constant_alpha else rng.uniform(0, 0.9, steps)
    reference = np.where(np.arange(steps) < 35, rng.uniform(-5, 5), rng.uniform(-5, 5))
    x, _, controller = run_noise_free(
        a, b, mu, alphas, reference, x0=rng.uniform(-5, 5), identification=identification
    )
    assert controller.status in (ControlStatus.DESIGNED, ControlStatus.PRIOR)
    for k in range(controller.window, steps):
        error, following = x[k] - reference[k], x[k + 1] - reference[k]
        scale = 1.0 + abs(x[k]) + abs(reference[k])
        assert abs(following - alphas[k] * error) <= 1e-6 * scale, (k, following, error)


def test_unstable_plant_is_caught_after_a_short_start_up() -> None:
    x, _, controller = run_noise_free(1.8, 1.0, -1.0, np.full(8, 0.3), np.zeros(8), x0=5.0)
    # The window grows from 3 rows: three excitation steps, then exact identification.
    assert controller.theta == pytest.approx([1.0, -1.8, 1.0], rel=1e-9)
    assert np.argmax(np.abs(x)) == 3
    x, _, _ = run_noise_free(1.8, 1.0, -1.0, np.full(40, 0.3), np.zeros(40), x0=5.0)
    assert np.all(np.isfinite(x))
    assert abs(x[-1]) < 1e-6


def test_saturated_requests_stay_in_bounds_and_state_converges_where_it_can() -> None:
    # §5.2's plant: the steady input for x = 15 is (1 − 0.95)·15 + 1 = 1.75, inside [−1, 5].
    reference = np.where(np.arange(200) < 50, 5.0, 15.0)
    x, u, _ = run_noise_free(
        0.95, 1.0, -1.0, np.full(200, 0.23), reference, x0=5.0, u_min=-1.0, u_max=5.0
    )
    assert np.all((u >= -1.0) & (u <= 5.0))
    assert np.any(u == 5.0)  # the set-point step saturates the input
    assert abs(x[-1] - 15.0) < 1e-6
    # An unreachable set-point: the input sits at its limit, nothing diverges or goes NaN.
    x, u, _ = run_noise_free(
        0.95, 1.0, -1.0, np.full(400, 0.23), np.full(400, 500.0), x0=5.0, u_min=-1.0, u_max=5.0
    )
    assert np.all(np.isfinite(u)) and np.all((u >= -1.0) & (u <= 5.0))
    assert abs(x[-1] - (5.0 - 1.0) / 0.05) < 1e-3  # the highest reachable speed (pole 0.95)


def test_fit_uses_the_applied_input_not_the_request() -> None:
    """A limit the controller does not know (driver override, actuator cap) must not poison θ."""
    a, b, mu = 0.9, 2.0, -0.5
    controller = ParameterInvariantController(window=20, horizon=10)
    x, applied = 4.0, None
    for k in range(80):
        request = controller.step(x, 0.3, 10.0, applied=applied)
        applied = min(request, 1.2) if k < 40 else request  # hidden cap, then released
        x = a * x + b * applied + mu
    assert controller.theta == pytest.approx([1 / b, -a / b, -mu / b], rel=1e-6)
    assert abs(x - 10.0) < 1e-6


def test_window_prefilled_by_observation_designs_on_the_first_step() -> None:
    rng = np.random.default_rng(2)
    a, b, mu = 0.99, 0.5, -0.2
    controller = ParameterInvariantController(window=20, horizon=10)
    x, u_prev = 10.0, None
    for _ in range(25):  # someone else drives: observe only
        controller.observe(x, u_prev)
        u_prev = float(rng.uniform(-1, 1))
        x = a * x + b * u_prev + mu
    assert controller.rows == 19
    u = controller.step(x, 0.5, 12.0, applied=u_prev)
    assert controller.status is ControlStatus.DESIGNED
    assert a * x + b * u + mu - 12.0 == pytest.approx(0.5 * (x - 12.0), abs=1e-9)


def test_planned_reference_is_tracked_along_the_horizon() -> None:
    controller = ParameterInvariantController(window=20, horizon=5)
    a, b, mu, x = 0.9, 1.0, 0.0, 0.0
    for k in range(30):
        ref = np.linspace(k * 0.1, (k + 5) * 0.1, 6)  # a ramp reference r(k..k+5)
        u = controller.step(x, 0.5, ref)
        x_next = a * x + b * u + mu
        if k >= 20:
            assert x_next - ref[1] == pytest.approx(0.5 * (x - ref[0]), abs=1e-9)
            assert controller.last_plan.size == 5
        x = x_next


def test_degenerate_windows_never_give_nan() -> None:
    controller = ParameterInvariantController(window=6, horizon=3, u_min=-10, u_max=10)
    outputs = [controller.step(3.0, alpha, 3.0, applied=0.0) for alpha in [0.0, 1.0] * 20]
    assert all(math.isfinite(u) and -10 <= u <= 10 for u in outputs)
    assert controller.status is ControlStatus.EXCITING  # constant data never determines θ
    big = ParameterInvariantController()
    for k in range(40):
        u = big.step(1e12 * (-1) ** k, 0.5, 0.0, applied=1e-12 * k)
        assert math.isfinite(u)


def test_on_noisy_closed_loop_data_the_papers_fit_learns_its_own_law() -> None:
    """Measured finding (docs/controller.md): regulation holds, identification does not.

    The applied input is an exact function of the noisy x̂(n), so regressing u on
    [x̂(n+1), x̂(n), 1] attenuates θ₁ = 1/b toward 0 step after step until the window
    only teaches the controller's own feedback law; that law still regulates §5.1.
    """
    rng = np.random.default_rng(4)
    gains = np.array([2.0, 3.0, 4.0, 5.0, 10.0])
    controller = ParameterInvariantController()
    x, theta1, states = 5.0, [], []
    for k in range(600):
        estimate = float(gains @ (gains * x + rng.standard_normal(5)) / (gains @ gains))
        u = controller.step(estimate, 0.288)
        x = 0.8 * x + u - 1.0 + rng.normal(0, 0.1)
        if k >= 300:
            assert controller.theta is not None
            theta1.append(controller.theta[0])
            states.append(x)
    assert abs(float(np.median(theta1))) < 0.05  # the true 1/b is 1
    assert float(np.sqrt(np.mean(np.square(states)))) < 0.2  # yet x is held near 0


def test_known_input_sign_rejects_implausible_fits() -> None:
    controller = ParameterInvariantController(window=8, horizon=3, input_gain_sign=1)
    x = 1.0
    for _ in range(12):
        u = controller.step(x, 0.5)
        x = 0.9 * x + 2.0 * u
    good = controller.theta
    assert good is not None and good[0] > 0
    # A window that says "more input, less state" is not believed: the last good fit designs.
    u = 1.0
    for _ in range(8):  # the plant flips the sign of its input gain (b = −2)
        controller.observe(x, u)
        u = -u
        x = 0.9 * x - 2.0 * u
    controller.step(x, 0.5, applied=u)
    assert controller.last_fit is not None and controller.last_fit.theta[0] < 0
    assert controller.status is ControlStatus.PRIOR
    assert controller.theta == pytest.approx(good)


def test_fit_keeps_the_prior_in_directions_the_data_cannot_see() -> None:
    x = np.full(10, 2.0)  # constant state: only θ₁ + θ₂ and θ₃ directions are not seen
    u = np.full(9, 1.0)
    prior = np.array([0.7, -0.2, 0.1])
    fit = fit_inverse_model(x, u, prior)
    assert fit.rank == 1 and math.isinf(fit.condition)
    phi = np.array([2.0, 2.0, 1.0])
    assert phi @ fit.theta == pytest.approx(1.0)
    # The change from the prior is the smallest in the column-scaled metric: along φ / scale².
    scale = np.linalg.norm(np.column_stack((x[1:], x[:-1], np.ones(9))), axis=0)
    direction = phi / scale**2
    change = fit.theta - prior
    assert change == pytest.approx(direction * (change @ direction) / (direction @ direction))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"window": 3}, "window"),
        ({"horizon": 0}, "horizon"),
        ({"u_min": 1.0, "u_max": 0.0}, "u_min"),
        ({"min_rows": 2}, "min_rows"),
        ({"excitation": -1.0}, "excitation"),
        ({"rcond": 0.0}, "rcond"),
        ({"identification": "magic"}, "identification"),
        ({"input_gain_sign": 2}, "input_gain_sign"),
    ],
)
def test_bad_settings_are_named(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(ValueError, match=f"^{name}"):
        ParameterInvariantController(**kwargs)  # type: ignore[arg-type]


def test_bad_step_arguments_are_named() -> None:
    controller = ParameterInvariantController(horizon=4)
    with pytest.raises(ValueError, match="^alpha"):
        controller.step(1.0, 1.5)
    with pytest.raises(ValueError, match="^estimate"):
        controller.step(math.nan, 0.5)
    with pytest.raises(ValueError, match="^setpoint"):
        controller.step(1.0, 0.5, [1.0, 2.0])
    controller.step(1.0, 0.5)
    with pytest.raises(ValueError, match="^applied"):
        controller.step(1.0, 0.5, applied=math.inf)


def test_reset_forgets_everything() -> None:
    controller = ParameterInvariantController()
    for k in range(30):
        controller.step(float(k % 7), 0.5)
    controller.reset()
    assert controller.rows == 0 and controller.theta is None
    assert controller.status is ControlStatus.IDLE


def test_an_unusable_window_keeps_the_gain_but_learns_the_new_road_load() -> None:
    """PRIOR designs with the last good a and b, but μ re-estimated on the window: a hill
    changes μ, and a stale μ locked a HIL run 3 m/s below its reference (docs/controller.md)."""
    from rpic_can.control import ParameterInvariantController

    a, b, mu_old, mu_new = 0.95, 2e-3, 0.4, -0.3
    c = ParameterInvariantController(identification="forward", input_gain_sign=1)
    c._theta = np.array([1 / b, -a / b, -mu_old / b])
    x, previous_u = 10.0, None
    for k in range(20):  # the road load changed: the window follows mu_new
        c.observe(x, previous_u)  # x(k) and the input applied over the step before it
        previous_u = 100.0 + 5.0 * (k % 3)
        x = a * x + b * previous_u + mu_new
    theta = c._prior_with_current_offset()
    assert theta[0] == pytest.approx(1 / b) and theta[1] == pytest.approx(-a / b)
    assert -theta[2] * b == pytest.approx(mu_new, abs=1e-9)
