"""Monte-Carlo over scenario × method × attack × seed, on several processes.

Every scenario family (the clean §5 scenarios) is run under every attack kind — attack
``none`` is the clean scenario itself and ``gaussian`` its ``-attack`` twin — with every
method, over the same seeds ``0..runs−1``; so methods are compared on identical noise.
Results are aggregated per (scenario, attack, method) and written as JSON and as a markdown
table.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.attacks import ATTACK_KINDS, AttackKind
from sim.methods import METHOD_NAMES
from sim.metrics import RunMetrics, compute_metrics
from sim.runner import MAX_STEPS, simulate
from sim.scenarios import SCENARIOS, Scenario, get_scenario

__all__ = [
    "FAMILIES",
    "MC_ATTACKS",
    "Combo",
    "aggregate",
    "markdown_table",
    "run_monte_carlo",
    "write_results",
]

FAMILIES: tuple[str, ...] = tuple(s.name for s in SCENARIOS.values() if s.family == s.name)
#: Attack labels: every kind, plus the Gaussian attack on a set redrawn every step.
MC_ATTACKS: tuple[str, ...] = (*ATTACK_KINDS, "gaussian-switching")


@dataclass(frozen=True)
class Combo:
    """One cell of the Monte-Carlo: a scenario family, an attack label and a method."""

    family: str
    attack: str
    method: str

    @property
    def scenario_name(self) -> str:
        """The paper's name where there is one (``cruise-attack``), else family/attack."""
        if self.attack == "none":
            return self.family
        if self.attack == "gaussian":
            return f"{self.family}-attack"
        return f"{self.family} / {self.attack}"

    def scenario(self) -> Scenario:
        """The scenario this cell runs."""
        base = get_scenario(self.family)
        if self.attack == "gaussian-switching":
            return base.with_attack("gaussian", switch_every=1)
        if self.attack not in ATTACK_KINDS:
            raise ValueError(f"attack: unknown {self.attack!r}, expected one of {MC_ATTACKS}")
        kind: AttackKind = self.attack  # type: ignore[assignment]
        return base.with_attack(kind)


def _run_chunk(combo: Combo, seeds: Sequence[int], steps: int | None) -> list[RunMetrics]:
    sc = combo.scenario()
    return [compute_metrics(simulate(sc, combo.method, s, steps)) for s in seeds]


def _stat(values: Iterable[float], how: str) -> float:
    arr = np.asarray(list(values), dtype=np.float64)
    if how == "median":  # infinities (diverged runs) count, NaN do not
        arr = arr[~np.isnan(arr)]
        return float(np.median(arr)) if arr.size else math.nan
    fin = arr[np.isfinite(arr)]
    if not fin.size:
        return math.nan
    if how == "mean":
        return float(np.mean(fin))
    if how == "max":
        return float(np.max(fin))
    return float(np.percentile(fin, 95))


def aggregate(combo: Combo, runs: Sequence[RunMetrics]) -> dict[str, Any]:
    """Summary of one cell over its runs (pooled divergence rate, medians, means)."""
    steps = sum(r.divergence_steps for r in runs)
    count = sum(r.divergence_count for r in runs)
    rates = [r.divergence_rate for r in runs]
    return {
        "scenario": combo.scenario_name,
        "family": combo.family,
        "attack": combo.attack,
        "method": combo.method,
        "runs": len(runs),
        "diverged_share": float(np.mean([r.diverged for r in runs])),
        "divergence_rate": count / steps if steps else math.nan,
        "divergence_count": count,
        "divergence_steps": steps,
        "divergence_rate_p95_per_run": _stat(rates, "p95"),
        "contraction_median": _stat((r.contraction_median for r in runs), "median"),
        "rms_error_median": _stat((r.rms_error for r in runs), "median"),
        "rms_error_mean": _stat((r.rms_error for r in runs), "mean"),
        "max_abs_error_max": _stat((r.max_abs_error for r in runs), "max"),
        "final_abs_error_median": _stat((r.final_abs_error for r in runs), "median"),
        "max_abs_u_max": _stat((r.max_abs_u for r in runs), "max"),
        "acceptance_attacked": _stat((r.acceptance_attacked for r in runs), "mean"),
        "acceptance_healthy": _stat((r.acceptance_healthy for r in runs), "mean"),
        "controller_exists": _stat((r.controller_exists for r in runs), "mean"),
        "estimate_bias_mean": _stat((r.estimate_bias for r in runs), "mean"),
        "estimate_rms_mean": _stat((r.estimate_rms for r in runs), "mean"),
        "theta1_final_median": _stat((r.theta1_final for r in runs), "median"),
        "theta1_small_share": _stat((r.theta1_small for r in runs), "mean"),
    }


def _check_names(what: str, names: Sequence[str], allowed: Sequence[str]) -> None:
    if not names:
        raise ValueError(f"{what}: need at least one, got none (choose from {tuple(allowed)})")
    for name in names:
        if name not in allowed:
            raise ValueError(f"{what}: unknown {name!r}, expected some of {tuple(allowed)}")
    twice = sorted({name for name in names if list(names).count(name) > 1})
    if twice:
        raise ValueError(f"{what}: {', '.join(map(repr, twice))} listed more than once")


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_monte_carlo(
    runs: int,
    families: Sequence[str] = FAMILIES,
    attacks: Sequence[str] = MC_ATTACKS,
    methods: Sequence[str] = METHOD_NAMES,
    steps: int | None = None,
    workers: int | None = None,
    chunk: int = 25,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Run every cell over seeds ``0..runs−1`` on ``workers`` processes (default: all cores).

    ``families``, ``attacks`` and ``methods`` are non-empty selections without repeats;
    ``steps`` (default: each scenario's length) is checked as :func:`sim.runner.simulate`
    does. ``progress``, if given, is called in this process with the number of runs just
    finished each time a batch of up to ``chunk`` runs completes (``len(cells) × runs`` in
    all); this function itself does no I/O.

    Returns ``{"config": ..., "cells": [aggregate, ...], "ticks": n, "elapsed_s": t}``.
    Raises ValueError naming the argument that is out of range or unknown.
    """
    if runs < 1:
        raise ValueError(f"runs: need at least one seed, got {runs}")
    if chunk < 1:
        raise ValueError(f"chunk: need at least one seed per task, got {chunk}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers: need at least one process, got {workers}")
    if steps is not None and not 1 <= steps <= MAX_STEPS:
        raise ValueError(f"steps: must be in 1..{MAX_STEPS}, got {steps}")
    _check_names("families", families, FAMILIES)
    _check_names("attacks", attacks, MC_ATTACKS)
    _check_names("methods", methods, METHOD_NAMES)
    n_workers = workers or os.cpu_count() or 1
    combos = [Combo(f, a, m) for f in families for a in attacks for m in methods]
    seeds = list(range(runs))
    tasks = [(c, seeds[i : i + chunk]) for c in combos for i in range(0, runs, chunk)]
    results: dict[Combo, list[RunMetrics]] = {c: [] for c in combos}
    t0 = time.perf_counter()
    if n_workers == 1:
        for c, s in tasks:
            results[c].extend(_run_chunk(c, s, steps))
            if progress is not None:
                progress(len(s))
    else:
        # Workers ignore SIGINT: Ctrl-C reaches the parent, which stops them (cancel_futures),
        # instead of every worker printing its own KeyboardInterrupt traceback.
        pool = ProcessPoolExecutor(max_workers=n_workers, initializer=_ignore_sigint)
        try:
            futures = [(c, pool.submit(_run_chunk, c, s, steps)) for c, s in tasks]
            if progress is not None:
                sizes = {fut: len(s) for (_, fut), (_, s) in zip(futures, tasks, strict=True)}
                for fut in as_completed(sizes):
                    progress(sizes[fut])
            for c, fut in futures:  # in submission order: each cell's seeds stay in order
                results[c].extend(fut.result())
        except BaseException:
            # Ctrl-C or a failed run: drop the queued chunks (only those running finish)
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
    elapsed = time.perf_counter() - t0
    ticks = sum((steps or get_scenario(c.family).steps) * runs for c in combos)
    return {
        "config": {
            "runs": runs,
            "seeds": f"0..{runs - 1}",
            "families": list(families),
            "attacks": list(attacks),
            "methods": list(methods),
            "steps": steps,
            "workers": n_workers,
            "warmup": {f: get_scenario(f).warmup for f in families},
        },
        "cells": [aggregate(c, results[c]) for c in combos],
        "ticks": ticks,
        "elapsed_s": elapsed,
    }


def _fmt(value: float, digits: int = 3) -> str:
    if isinstance(value, float) and math.isnan(value):
        return "–"
    if isinstance(value, float) and math.isinf(value):
        return "∞"
    return f"{value:.{digits}f}"


def markdown_table(results: dict[str, Any]) -> str:
    """The results as markdown: one table per scenario family."""
    cfg = results["config"]
    lines = [
        f"Monte-Carlo: {cfg['runs']} seeds ({cfg['seeds']}) per cell, "
        f"warm-up {cfg['warmup']} steps excluded. div = pooled "
        "Pr[e(k+1)² ≥ e(k)² | e(k)² ≥ η] (α* = 0.1); RMS = median over runs of the RMS "
        "tracking error; max|u| over all runs; acc att/healthy = share of attacked/healthy "
        "sensor readings trusted; exists = share of steps with a controller (Cor. 2); "
        "bias = mean x̂ − x; θ₁ = median final θ₁ (true 1/b = 1); θ₁≈0 = share of steps with "
        "|θ₁| < 0.1; lost = share of runs whose state left ±1e6.",
        "",
    ]
    header = (
        "| attack | method | div | RMS | final err | max\\|u\\| | acc att | acc healthy "
        "| exists | bias | θ₁ | θ₁≈0 | lost |"
    )
    for fam in cfg["families"]:
        lines += [f"### {fam}", "", header, "|" + "---|" * 13]
        for cell in results["cells"]:
            if cell["family"] != fam:
                continue
            lines.append(
                "| "
                + " | ".join(
                    [
                        cell["attack"],
                        cell["method"],
                        _fmt(cell["divergence_rate"]),
                        _fmt(cell["rms_error_median"]),
                        _fmt(cell["final_abs_error_median"], 2),
                        _fmt(cell["max_abs_u_max"], 2),
                        _fmt(cell["acceptance_attacked"], 2),
                        _fmt(cell["acceptance_healthy"], 2),
                        _fmt(cell["controller_exists"], 2),
                        _fmt(cell["estimate_bias_mean"]),
                        _fmt(cell["theta1_final_median"], 2),
                        _fmt(cell["theta1_small_share"], 2),
                        _fmt(cell["diverged_share"], 2),
                    ]
                )
                + " |"
            )
        lines.append("")
    return "\n".join(lines)


def write_results(results: dict[str, Any], out: Path) -> tuple[Path, Path]:
    """Write ``out/results.json`` and ``out/results.md``; return their paths."""
    out.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out / "results.json", out / "results.md"

    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v

    json_path.write_text(json.dumps(clean(results), indent=1, allow_nan=False) + "\n")
    md_path.write_text(markdown_table(results) + "\n")
    return json_path, md_path
