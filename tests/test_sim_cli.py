"""``python -m sim``: run (CSV, figure, metrics, rerun recording) and monte-carlo."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def test_run_writes_trajectory_figure_and_metrics(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "sim", "run", "disturbance-stable-attack", "--seed", "3",
         "--steps", "60", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    with (out / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 60
    for col in ("k", "x", "estimate", "u", "alpha", "setpoint", "theta1"):
        assert col in rows[0]
    for i in range(1, 6):
        assert f"y_{i}" in rows[0] and f"trusted_{i}" in rows[0]
        assert {r[f"trusted_{i}"] for r in rows} <= {"0", "1"}
    assert {r["attacked_1"] for r in rows} == {"1"} and {r["attacked_2"] for r in rows} == {"0"}
    figure = out / "figure.png"
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert figure.stat().st_size < 200_000
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["divergence_steps"] >= metrics["divergence_count"] >= 0


def test_run_with_attack_override_and_switching(tmp_path: Path) -> None:
    out = tmp_path / "bias"
    assert main(["run", "cruise", "--attack", "bias", "--switch-every", "5", "--steps", "40",
                 "--out", str(out)]) == 0  # fmt: skip
    with (out / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    attacked = [tuple(r[f"attacked_{i}"] for i in (1, 2, 3)) for r in rows]
    assert all(a.count("1") == 1 for a in attacked)
    assert len(set(attacked)) > 1  # the attacked sensor moved


def test_run_rrd_records_through_telemetry(tmp_path: Path) -> None:
    import rerun.chunk as rerun_chunk

    out = tmp_path / "rrd"
    assert main(["run", "cruise-attack", "--steps", "30", "--out", str(out), "--rrd"]) == 0
    path = out / "recording.rrd"
    assert path.stat().st_size > 0
    entities = {str(chunk.entity_path) for chunk in rerun_chunk.RrdReader(path).stream()}
    for entity in ("/speed/estimate", "/speed/truth", "/alpha/used", "/selection/sensor_3"):
        assert entity in entities, sorted(entities)


def test_monte_carlo_writes_json_and_table(tmp_path: Path) -> None:
    out = tmp_path / "mc"
    assert main(["monte-carlo", "--runs", "3", "--scenarios", "cruise", "--attacks",
                 "none,gaussian,bias", "--methods", "rpic,mean,pi", "--workers", "2",
                 "--steps", "80", "--out", str(out)]) == 0  # fmt: skip
    results = json.loads((out / "results.json").read_text())
    cells = results["cells"]
    assert len(cells) == 9 and all(c["runs"] == 3 for c in cells)
    names = {c["scenario"] for c in cells}
    assert names == {"cruise", "cruise-attack", "cruise / bias"}
    bias_mean = next(c for c in cells if c["attack"] == "bias" and c["method"] == "mean")
    bias_rpic = next(c for c in cells if c["attack"] == "bias" and c["method"] == "rpic")
    assert bias_mean["estimate_bias_mean"] > 5 * abs(bias_rpic["estimate_bias_mean"])
    table = (out / "results.md").read_text()
    assert "### cruise" in table and table.count("| rpic |") == 3


def test_subcommands_are_registered_and_bad_input_is_refused() -> None:
    parser = build_parser()
    assert parser.parse_args(["run", "cruise", "--out", "x"]).command == "run"
    assert parser.parse_args(["monte-carlo", "--out", "x"]).runs == 200
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "no-such-scenario", "--out", "x"])
    with pytest.raises(SystemExit):
        parser.parse_args(["monte-carlo", "--methods", "rpic,nope", "--out", "x"])


@pytest.mark.parametrize("workers", [1, 2])
def test_monte_carlo_reports_progress_without_changing_results(workers: int) -> None:
    from sim.montecarlo import run_monte_carlo

    done: list[int] = []
    kwargs = {"families": ["cruise"], "attacks": ["none", "bias"], "methods": ["rpic"]}
    with_progress = run_monte_carlo(
        5, **kwargs, steps=30, workers=workers, chunk=2, progress=done.append
    )
    assert sum(done) == 2 * 5 and sorted(done) == [1, 1, 2, 2, 2, 2]
    plain = run_monte_carlo(5, **kwargs, steps=30, workers=1, chunk=2)
    assert json.dumps(with_progress["cells"]) == json.dumps(plain["cells"])


def test_monte_carlo_refuses_empty_repeated_or_bad_selections() -> None:
    from sim.montecarlo import run_monte_carlo

    for kwargs, name in [
        ({"families": []}, "families"),
        ({"families": ["cruise", "cruise"]}, "families"),
        ({"families": ["cruise-attack"]}, "families"),
        ({"attacks": []}, "attacks"),
        ({"methods": ["nope"]}, "methods"),
        ({"workers": -1}, "workers"),
        ({"workers": 0}, "workers"),
        ({"steps": 0}, "steps"),
    ]:
        with pytest.raises(ValueError, match=f"^{name}: "):
            run_monte_carlo(1, **kwargs)  # type: ignore[arg-type]
