"""The ``rpic-can`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from rpic_can.control import ParameterInvariantController
from rpic_can.design import design_alpha
from rpic_can.fusion import fuse


def _demo_closed_loop(steps: int, seed: int, a: float) -> int:
    """A short closed loop of the paper's §5.1 (b=1, C=[2,3,4,5,10], μ=−1, σ=0.01)."""
    rng = np.random.default_rng(seed)
    gains = np.array([2.0, 3.0, 4.0, 5.0, 10.0])
    x, mu, sigma, alpha_star, eta = 5.0, -1.0, 0.01, 0.1, 1.0
    controller = ParameterInvariantController(window=20, horizon=10)
    trusted = np.zeros(gains.size)
    errors = []
    for _k in range(steps):
        y = gains * x + rng.standard_normal(gains.size)
        fused = fuse(y, gains)
        alpha = design_alpha(alpha_star, eta, sigma, fused.information).alpha
        u = controller.step(fused.estimate, alpha)
        trusted += fused.mask
        errors.append(abs(fused.estimate - x))
        x = a * x + u + mu + rng.normal(0.0, np.sqrt(sigma))
    print(f"§5.1 closed loop, a={a}, {steps} steps, seed {seed}")
    print(f"  final |x| = {abs(x):.3f} (started at 5)")
    print(f"  mean |x̂ − x| = {np.mean(errors):.3f}")
    print(
        "  share of ticks each sensor was trusted: "
        + ", ".join(f"{t / steps:.2f}" for t in trusted)
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rpic-can", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run a short simulated closed loop and print its result")
    demo.add_argument("--steps", type=int, default=100)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--a", type=float, default=1.8, help="plant pole (1.8: unstable)")
    args = parser.parse_args(argv)
    if args.command == "demo":
        return _demo_closed_loop(args.steps, args.seed, args.a)
    return 2


if __name__ == "__main__":
    sys.exit(main())
