"""Record a cruise-attack run to an .rrd, and render an .rrd's telemetry to a PNG.

``record``: the paper's §5.2 cruise plant ``x(k+1) = 0.95 x + u − 1 + w`` (σ = 0.01), sensors
``C = [2, 3, 4]`` with unit noise, sensor 3 attacked with N(0, 10) noise from the start, set-point
5 → 15 at step 50, ``u ∈ [−1, 5]``, α* = 0.1, η = 1 — run through the project's own core
(``fuse`` → ``design_alpha`` → ``ParameterInvariantController``) and written through
:class:`rpic_can.telemetry.Telemetry`, exactly as the daemon would.

``render``: reads the entities back with rerun's own reader (``rerun.chunk.RrdReader``) and draws
them with matplotlib in the layout of the default blueprint (state, ‖x − r‖ with √η, input,
sensor selection, α, service). This is a rendering of the recorded data, not a screenshot of the
rerun viewer.

Usage::

    .venv/bin/python tools/render_rrd.py record /tmp/cruise_attack.rrd [--steps 200] [--seed 1]
    .venv/bin/python tools/render_rrd.py render /tmp/cruise_attack.rrd docs/img/dashboard.png
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from sim.cli import int_at_least


def record(path: Path, steps: int = 200, seed: int = 1) -> None:
    """Run the cruise-attack scenario and save its telemetry to ``path``."""
    from rpic_can.control import ParameterInvariantController
    from rpic_can.design import design_alpha
    from rpic_can.fusion import fuse
    from rpic_can.telemetry import Telemetry, TelemetryConfig, TickRecord

    rng = np.random.default_rng(seed)
    c = np.array([2.0, 3.0, 4.0])
    controller = ParameterInvariantController(u_min=-1.0, u_max=5.0)
    x = 5.0
    cfg = TelemetryConfig(save_path=path, file_footer=True, queue_size=steps + 16)
    names = ["sensor_1", "sensor_2", "sensor_3_attacked"]
    with Telemetry(
        cfg,
        names,
        u_limits=(-1.0, 5.0),
        eta=1.0,
        state_unit="km/h",
        input_unit="input",
        recording_id=f"cruise-attack-{seed}",
    ) as telemetry:
        telemetry.event(0, 0.0, "engaged, set-point 5 km/h")
        for k in range(steps):
            r = 5.0 if k < 50 else 15.0
            if k == 50:
                telemetry.event(k, float(k), "set-point 15 km/h")
            y = c * x + rng.normal(0.0, 1.0, 3)
            y[2] += rng.normal(0.0, math.sqrt(10.0))
            fused = fuse(y, c)
            design = design_alpha(0.1, 1.0, 0.01, fused.information)
            u = controller.step(fused.estimate, design.alpha, setpoint=r)
            telemetry.log(
                TickRecord(
                    tick=k,
                    time_s=float(k),
                    raw_speeds=tuple(float(v) for v in y / c),
                    trusted=tuple(bool(b) for b in fused.mask),
                    estimate=fused.estimate,
                    alpha=design.alpha,
                    alpha_bound=design.bound,
                    setpoint=r,
                    u_requested=u,
                    u_applied=u,
                    truth=x,
                    state="engaged",
                )
            )
            x = 0.95 * x + u - 1.0 + rng.normal(0.0, 0.1)


def read(path: Path) -> dict[str, dict[str, Any]]:
    """Per entity: ``tick`` (int array), ``values`` (float array, rows × instances) or
    ``states`` (list of str), and the static series ``names``."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    rows: dict[str, dict[str, list[Any]]] = defaultdict(lambda: defaultdict(list))
    names: dict[str, list[str]] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        chunks = list(RrdReader(path).stream())
    for chunk in chunks:
        batch = chunk.to_record_batch()
        cols = dict(zip(batch.schema.names, batch.columns, strict=True))
        if chunk.is_static:
            for key in ("SeriesLines:names", "SeriesPoints:names"):
                if key in cols:
                    names[chunk.entity_path] = cols[key].to_pylist()[0]
            continue
        if "tick" not in cols:
            continue
        out = rows[chunk.entity_path]
        out["tick"].extend(cols["tick"].cast(pa.int64()).to_pylist())
        for key, label in (
            ("Scalars:scalars", "values"),
            ("StateChange:state", "states"),
            ("TextLog:text", "texts"),
        ):
            if key in cols:
                out[label].extend(v[0] if len(v) == 1 else v for v in cols[key].to_pylist())
    result: dict[str, dict[str, Any]] = {}
    for entity, data in rows.items():
        order = np.argsort(data["tick"], kind="stable")
        entry: dict[str, Any] = {"tick": np.asarray(data["tick"])[order]}
        if "values" in data:
            entry["values"] = np.asarray(data["values"], dtype=float)[order]
        for label in ("states", "texts"):
            if label in data:
                entry[label] = [data[label][i] for i in order]
        entry["names"] = names.get(entity, [entity.rsplit("/", 1)[-1]])
        result[entity] = entry
    return result


def render(path: Path, png: Path, title: str | None = None) -> None:
    """Draw the recording in the default blueprint's layout and save it as ``png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = read(path)
    fig, axes = plt.subplots(
        6,
        1,
        figsize=(10, 12),
        sharex=True,
        gridspec_kw={"height_ratios": [3, 2, 2, 1.6, 2, 0.8]},
        constrained_layout=True,
    )

    def line(ax: Any, entity: str, **kw: Any) -> None:
        if entity in data:
            e = data[entity]
            ax.plot(e["tick"], e["values"], label=e["names"][0], **kw)

    ax = axes[0]
    raw = sorted(k for k in data if k.startswith("/speed/raw/"))
    for entity in raw:
        line(ax, entity, lw=0.8, alpha=0.6)
    line(ax, "/speed/truth", color="k", lw=1.2)
    line(ax, "/speed/estimate", color="tab:red", lw=1.8)
    line(ax, "/speed/setpoint", color="grey", lw=1.2, ls="--")
    ax.set_title("State: sensors, estimate, set-point  (/speed)", loc="left", fontsize=10)
    ax.legend(fontsize=7, ncol=3, loc="lower right")
    ax.set_ylim(-5, 25)

    ax = axes[1]
    if "/tracking/true_error" in data:
        line(ax, "/tracking/true_error", color="k", lw=1.0)
    if "/tracking/estimate_error" in data:
        e = data["/tracking/estimate_error"]
        ax.plot(e["tick"], e["values"], "x", ms=3, color="tab:red", label=e["names"][0])
    line(ax, "/tracking/sqrt_eta", color="grey", ls="--")
    ax.set_title("‖x − r‖ with √η  (/tracking)", loc="left", fontsize=10)
    ax.legend(fontsize=7, loc="upper right")

    ax = axes[2]
    line(ax, "/torque/requested", color="tab:blue", lw=1.2)
    line(ax, "/torque/applied", color="tab:green", lw=0.8, ls=":")
    if "/torque/limits" in data:
        e = data["/torque/limits"]
        for j in range(e["values"].shape[1]):
            ax.plot(e["tick"], e["values"][:, j], color="grey", ls="--", lw=0.8)
    ax.set_title("Input: requested, applied, limits  (/torque)", loc="left", fontsize=10)
    ax.legend(fontsize=7, loc="upper right")

    ax = axes[3]
    sel = sorted(k for k in data if k.startswith("/selection/"))
    for i, entity in enumerate(sel):
        e = data[entity]
        on = e["values"] > 0.5
        ax.plot(e["tick"][on], np.full(on.sum(), i + 1), "x", ms=3, color=f"C{i}")
    ax.set_yticks(range(1, len(sel) + 1), [s.rsplit("/", 1)[-1] for s in sel], fontsize=7)
    ax.set_ylim(0.4, len(sel) + 0.6)
    ax.set_title("Sensor selection: × = trusted  (/selection)", loc="left", fontsize=10)

    ax = axes[4]
    line(ax, "/alpha/used", color="tab:blue", lw=1.2)
    line(ax, "/alpha/bound", color="tab:orange", lw=0.8, ls="--")
    ax.set_ylim(0, 1.05)
    ax.set_title("α used and Proposition 3 bound  (/alpha)", loc="left", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")

    ax = axes[5]
    lanes = [k for k in ("/service/state", "/service/fault") if k in data]
    for i, entity in enumerate(lanes):
        e = data[entity]
        states = e["states"]
        start = 0
        for j in range(1, len(states) + 1):
            if j == len(states) or states[j] != states[start]:
                if states[start]:
                    t0, t1 = e["tick"][start], e["tick"][j - 1] + 1
                    ax.barh(i, t1 - t0, left=t0, height=0.6, color=f"C{i + 2}", alpha=0.5)
                    ax.text(t0 + 1, i, states[start], va="center", fontsize=7)
                start = j
    ax.set_yticks(range(len(lanes)), [s.rsplit("/", 1)[-1] for s in lanes], fontsize=7)
    ax.set_title("Service state / fault  (/service)", loc="left", fontsize=10)
    ax.set_xlabel("tick")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.savefig(png, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Exit 0 done, 2 a bad argument or an input that is not an .rrd (one line, no traceback)."""
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser(
        "record",
        help="record a cruise-attack run",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    rec.add_argument("rrd", type=Path, help="the .rrd file to write")
    rec.add_argument("--steps", type=int_at_least(1), default=200, help="control periods")
    rec.add_argument("--seed", type=int_at_least(0), default=1, help="noise seed")
    ren = sub.add_parser(
        "render",
        help="render an .rrd to a PNG",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ren.add_argument("rrd", type=Path, help="the recording to read")
    ren.add_argument("png", type=Path, help="the figure to write")
    ren.add_argument("--title", default=None, help="figure title (default: the file name)")
    args = parser.parse_args(argv)
    try:
        if args.command == "record":
            if args.rrd.is_dir():
                parser.error(f"rrd: {args.rrd} is a directory")
            record(args.rrd, args.steps, args.seed)
        else:
            if not args.rrd.is_file():
                what = "is a directory" if args.rrd.is_dir() else "does not exist"
                parser.error(f"rrd: {args.rrd} {what}")
            render(args.rrd, args.png, args.title)
    except (ValueError, RuntimeError, OSError) as error:  # rerun's reader: not an .rrd
        print(f"render_rrd.py: {args.command}: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
