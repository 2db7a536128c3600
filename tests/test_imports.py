"""What a process on the bus imports before it can start.

The daemon restarts under systemd after a fault, and in the emulated HIL VM its imports are most
of its start-up (docs/vcan-vm.md): ``scipy.stats`` and ``scipy.signal`` each cost about 0.4 s on
the host (x40 in the VM), matplotlib 0.3 s plus a font-cache build on a fresh home. The daemon and
the bus tools (``sim vehicle``, ``sim attack``) need none of them; the commands that draw or run
Monte Carlo import them when they run.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("scipy.stats", "scipy.signal", "matplotlib", "rerun")


def heavy_of(modules: set[str]) -> list[str]:
    """The modules among ``modules`` that are one of HEAVY or inside one."""
    return sorted(m for m in modules for h in HEAVY if m == h or m.startswith(h + "."))


def imported_names(source: str) -> list[str]:
    """The modules a source file imports (``import a.b`` and ``from a.b import c``: ``a.b``),
    anywhere in it, function bodies included."""
    names: list[str] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names.append(node.module or "")
    return names


def _imported(code: str) -> set[str]:
    probe = f"{code}\nimport sys\nprint(' '.join(sorted(sys.modules)))"
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True
    )
    return set(done.stdout.split())


@pytest.mark.parametrize(
    "code",
    [
        "import rpic_can.service, rpic_can.cli",
        # every subcommand's parser is built for `python -m sim vehicle|attack ...`
        "import sim.cli; sim.cli.build_parser()",
    ],
)
def test_the_daemon_and_the_bus_tools_start_without_the_heavy_libraries(code: str) -> None:
    loaded = _imported(code)
    heavy = heavy_of(loaded)
    assert not heavy, f"{code!r} imports {heavy[:5]}"


@pytest.mark.parametrize("command", ["vehicle", "attack"])
def test_the_car_and_the_attacker_start_without_the_service_and_scipy(command: str) -> None:
    """``python -m sim vehicle|attack`` builds only its own parser and imports neither the
    service, its controller nor SciPy (in the HIL VM they made the car's start about a minute;
    measured here: 1.30 s → 0.68 s for the car, 1.42 s → 0.58 s for the attacker)."""
    loaded = _imported(
        f"import sim.cli; sim.cli.build_parser(sim.cli._named_command([{command!r}]))"
    )
    unwanted = {"rpic_can.service", "rpic_can.cruise", "rpic_can.control", "scipy"}
    assert f"sim.cmd_{command}" in loaded
    assert not unwanted & loaded, sorted(unwanted & loaded)
    from sim.cli import COMMAND_MODULES

    others = set(COMMAND_MODULES.values())
    assert loaded & others == {f"sim.cmd_{command}"}


def test_the_full_parser_still_lists_every_subcommand() -> None:
    """``python -m sim --help`` (no subcommand named) builds them all."""
    from sim import cli

    assert cli._named_command(["--help"]) is None
    assert cli._named_command(["vehicl"]) is None
    choices = cli.build_parser()._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    assert list(choices) == list(cli.COMMAND_MODULES)


@pytest.mark.parametrize("heavy", ["scipy.stats", "scipy.signal", "matplotlib"])
def test_the_probe_sees_each_heavy_import(heavy: str) -> None:
    """The check above can fail: importing any of them is seen."""
    assert heavy_of(_imported(f"import {heavy}"))[:1] == [heavy]
    assert heavy_of({"scipy", "scipy.special", "scipy.statsmodels_like", "matplotlibx"}) == []


def test_benchmarks_import_nothing_from_the_tests() -> None:
    """What a benchmark measures lives in the package or the simulator, not in a test module."""
    root = Path(__file__).resolve().parents[1]
    test_modules = {p.stem for p in (root / "tests").glob("*.py")} | {
        p.name for p in (root / "tests").iterdir() if p.is_dir()
    }
    for bench in sorted((root / "benchmarks").glob("*.py")):
        source = bench.read_text(encoding="utf-8")
        assert '"tests"' not in source, f"{bench.name} puts tests/ on its path"
        for name in imported_names(source):
            assert name.split(".")[0] not in test_modules | {"tests"}, (bench.name, name)


def test_the_service_package_never_imports_the_simulator() -> None:
    """rpic_can/ works where sim/ is not installed: no module of it imports sim (the demo
    comes in through the rpic_can.commands entry point, found only when asked for)."""
    root = Path(__file__).resolve().parents[1]
    upward = []
    for path in sorted((root / "rpic_can").glob("*.py")):
        names = imported_names(path.read_text())
        upward += [f"{path.name}: {n}" for n in names if n == "sim" or n.startswith("sim.")]
    assert not upward, upward
    assert "sim" not in _imported("import rpic_can.cli; rpic_can.cli.build_parser()")


def test_the_demo_command_comes_from_the_entry_point_and_says_so_when_missing(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import importlib.metadata

    from rpic_can import cli

    points = importlib.metadata.entry_points(group=cli.EXTENSION_GROUP, name="demo")
    assert [p.value for p in points] == ["sim.demo_cli:main"]
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda **_: ())
    assert cli.main(["demo", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert "rpic-can demo: not available" in err and "simulator (sim/)" in err


def test_validating_a_configuration_does_not_load_the_rerun_adapter() -> None:
    """config.py composes the telemetry section from rpic_can.telemetry_config, not from the
    adapter (issue 12: ENTITY_GROUPS moved out of it)."""
    loaded = _imported("import rpic_can.config; rpic_can.config.parse_config({})")
    assert "rpic_can.telemetry_config" in loaded
    assert "rpic_can.telemetry" not in loaded and not heavy_of(loaded)
