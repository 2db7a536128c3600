"""The demo's figure (``demo.png``): what the car did, what the sensors said, whom fusion trusted.

Six panels over the simulator's time: the speeds (true, fused estimate, shaped reference, set
speed); every sensor's raw reading (the lie of an attacked sensor shows here); the torque
request and the applied torque; the sensors fusion trusted; α with its bound; the gate's
state with a strip of the fault codes. A dashed red line marks where each attack starts, a
dotted grey one each event of the driver's script.

The figure's series come decimated (:class:`sim.demo_trace.SeriesView`); the trust raster and
the fault strip are reduced once more to the axis' width in pixels. The raster's colour is the
share of ticks each sensor was trusted in the pixel; beneath it a dark red mark, drawn at least
a pixel wide, shows every pixel in which the sensor was excluded even once (the bins' minimum);
the fault strip takes the bins' maximum the same way. So a sensor excluded for a single tick,
or a one-tick fault, stays visible in an hour's drive.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from rpic_can.safety import GateState
from sim.demo_trace import DemoRecorder, SeriesView

__all__ = ["bin_reduce", "demo_figure", "save_demo_figure"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

WIDTH_IN = 10.0
HEIGHT_IN = 13.0
DPI = 80
_LEFT, _RIGHT = 0.085, 0.985
RAW_SENSOR_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown")


def bin_reduce(
    values: npt.ArrayLike, bins: int, how: Literal["min", "max", "mean"]
) -> tuple[IntArray, FloatArray]:
    """Reduce ``values`` (rows: samples in time order) to at most ``bins`` rows.

    Consecutive rows are grouped into ``bins`` groups as even as can be; each group becomes
    its minimum, maximum or mean (``how``), NaNs left out (all NaN: NaN). Returns the index of
    each group's first row and the reduced rows. With no more rows than ``bins`` the rows come
    back as they are. With ``min`` (``max``), one low (high) row anywhere is in the result.
    """
    data = np.asarray(values, dtype=np.float64)
    if bins < 1:
        raise ValueError(f"bins: must be >= 1, got {bins}")
    n = data.shape[0]
    if n <= bins:
        return np.arange(n, dtype=np.intp), data.copy()
    starts = np.floor(np.arange(bins) * (n / bins)).astype(np.intp)
    missing = np.isnan(data)
    present = np.add.reduceat(~missing, starts, axis=0)
    reduced: FloatArray
    if how == "mean":
        reduced = np.add.reduceat(np.where(missing, 0.0, data), starts, axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            reduced = reduced / present
    else:
        fill = np.inf if how == "min" else -np.inf
        ufunc = np.minimum if how == "min" else np.maximum
        reduced = ufunc.reduceat(np.where(missing, fill, data), starts, axis=0)
    reduced[present == 0] = np.nan
    return starts, reduced


def _runs(mask: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    """``(first, last + 1)`` of each run of True in ``mask``."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _bars(
    ax: Axes,
    starts_s: FloatArray,
    ends_s: FloatArray,
    mask: npt.NDArray[np.bool_],
    y: float,
    min_width_s: float,
    colour: str,
    label: str | None = None,
    height: float = 0.7,
) -> None:
    spans = [
        (float(starts_s[a]), max(float(ends_s[b - 1] - starts_s[a]), min_width_s))
        for a, b in _runs(mask)
    ]
    if spans:
        ax.broken_barh(spans, (y - height / 2, height), facecolors=colour, label=label)


def _pixel_bins(
    view: SeriesView, column: int, end_s: float, px: int, how: Literal["min", "max", "mean"]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One column reduced to ``px`` bins: (start s, end s, reduced value) per bin, from the
    stored bins' minimum, maximum or mean."""
    source = {"min": view.low, "max": view.high, "mean": view.mean}[how]
    starts, reduced = bin_reduce(source[:, column], px, how)
    bin_starts = view.time_s[starts]
    bin_ends = np.append(bin_starts[1:], end_s)
    return bin_starts, bin_ends, reduced


def demo_figure(
    recorder: DemoRecorder,
    *,
    title: str,
    attack_marks: Sequence[tuple[float, str]] = (),
    event_marks: Sequence[tuple[float, str]] = (),
    attacked: Sequence[str] = (),
    dpi: int = DPI,
) -> Figure:
    """The figure of the drive ``recorder`` holds (at least one tick).

    ``attack_marks`` / ``event_marks``: (time s, label) of each attack's start and each script
    event, on the simulator's clock; ``attacked``: the sensors under attack (starred on the
    trust raster).
    """
    series = recorder.series
    if series is None or recorder.ticks == 0:
        raise ValueError("recorder: holds no tick to draw")
    view = series.view()
    t = view.time_s
    end_s = float(t[-1]) + view.width * recorder.tick_s if t.size else 0.0
    sensors = recorder.sensors
    fig = Figure(figsize=(WIDTH_IN, HEIGHT_IN), dpi=dpi)
    fig.subplots_adjust(left=_LEFT, right=_RIGHT, top=0.935, bottom=0.045, hspace=0.2)
    fig.suptitle(title, fontsize=10)
    axes = fig.subplots(6, 1, sharex=True, height_ratios=(3, 3, 2, 1.6, 1.6, 1.6))
    px = max(1, int((_RIGHT - _LEFT) * WIDTH_IN * dpi))
    px_s = max(end_s - (float(t[0]) if t.size else 0.0), recorder.tick_s) / px

    def mean(name: str) -> FloatArray:
        return view.mean[:, view.column(name)]

    ax = axes[0]
    ax.plot(t, mean("true"), label="true speed", lw=1.6, color="k")
    ax.plot(t, mean("estimate"), label="fused estimate", lw=0.8, color="tab:blue")
    ax.plot(t, mean("reference"), "--", label="shaped reference", lw=1.0, color="tab:green")
    ax.plot(t, mean("set"), ":", label="set speed", lw=1.2, color="tab:red")
    ax.set_ylabel("speed [m/s]")
    ax.legend(loc="lower right", fontsize=7, ncol=2)

    ax = axes[1]
    for i, s in enumerate(sensors):
        c = view.column(f"raw {s}")
        colour = RAW_SENSOR_COLOURS[i % len(RAW_SENSOR_COLOURS)]
        if view.width > 1:
            ax.fill_between(t, view.low[:, c], view.high[:, c], color=colour, alpha=0.2, lw=0)
        ax.plot(t, view.mean[:, c], lw=0.8, color=colour, label=s)
    ax.plot(t, mean("true"), lw=0.8, color="k", ls="--", label="true")
    ax.set_ylabel("raw readings [m/s]")
    ax.legend(loc="lower right", fontsize=7, ncol=len(sensors) + 1)

    ax = axes[2]
    ax.plot(t, mean("request"), label="request", lw=0.9)
    ax.plot(t, mean("applied"), label="applied", lw=0.9)
    ax.set_ylabel("torque [N·m]")
    ax.legend(loc="lower center", fontsize=7, ncol=2)

    ax = axes[3]
    # Each row: the share of ticks the sensor was trusted (colour), and below it a mark
    # wherever it was excluded at least once — a pixel wide at least, so one tick shows.
    cmap = colormaps["RdYlGn"]
    for i, s in enumerate(sensors):
        column = view.column(f"trusted {s}")
        starts, ends, share = _pixel_bins(view, column, end_s, px, "mean")
        ok = np.isfinite(share)
        ax.broken_barh(
            [(float(a), float(b - a)) for a, b in zip(starts[ok], ends[ok], strict=True)],
            (i - 0.42, 0.56),
            facecolors=[cmap(float(v)) for v in share[ok]],
            linewidth=0,
        )
        starts, ends, low = _pixel_bins(view, column, end_s, px, "min")
        _bars(ax, starts, ends, low == 0.0, i + 0.27, px_s, "darkred", height=0.16)
    names = [f"{s}*" if s in attacked else s for s in sensors]
    ax.set_yticks(range(len(sensors)), names, fontsize=7)
    ax.set_ylim(len(sensors) - 0.5, -0.5)
    ax.set_ylabel("trusted")
    ax.set_title(
        "colour: share of ticks fusion trusted the sensor; dark red below: excluded at least "
        "once" + ("; *: attacked" if attacked else ""),
        fontsize=7,
        loc="left",
        pad=2,
    )

    ax = axes[4]
    ax.plot(t, mean("alpha"), label="α used", lw=0.9)
    ax.plot(t, mean("alpha bound"), ":", label="Prop. 3 bound", lw=0.9)
    ax.set_ylabel("α per period")
    ax.legend(loc="lower right", fontsize=7)

    ax = axes[5]
    state = view.column("state")
    ax.step(t, view.high[:, state], where="post", color="tab:blue", lw=1.0)
    if view.width > 1:
        ax.step(t, view.low[:, state], where="post", color="tab:blue", lw=1.0)
    fault_row = max(s.value for s in GateState) + 1.0
    starts, ends, worst = _pixel_bins(view, view.column("fault"), end_s, px, "max")
    colours = ("tab:red", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive")
    for j, code in enumerate(sorted(recorder.faults_seen)):
        _bars(
            ax,
            starts,
            ends,
            worst == float(code),
            fault_row,
            px_s,
            colours[j % len(colours)],
            label=f"fault {int(code)}: {code.name.lower()}",
        )
    labels = [s.name.lower() for s in GateState]
    ax.set_yticks([*(s.value for s in GateState), fault_row], [*labels, "fault code"], fontsize=7)
    ax.set_ylim(-0.6, fault_row + 0.6)
    if recorder.faults_seen:
        ax.legend(loc="upper left", fontsize=7)
    else:
        ax.text(
            0.99,
            0.93,
            "no fault reported",
            ha="right",
            va="top",
            fontsize=7,
            transform=ax.transAxes,
        )
    ax.set_xlabel("time [s] (simulator clock)")

    for a in axes:
        a.grid(True, lw=0.3)
        for at_s, _ in event_marks:
            a.axvline(at_s, color="0.55", ls=":", lw=0.8)
        for at_s, _ in attack_marks:
            a.axvline(at_s, color="tab:red", ls="--", lw=1.1)
    top = axes[0]
    for at_s, label in event_marks:
        top.annotate(
            label,
            (at_s, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(2, -2),
            textcoords="offset points",
            fontsize=6.5,
            color="0.35",
            va="top",
            rotation=90,
        )
    for j, (at_s, label) in enumerate(attack_marks):
        axes[1].annotate(
            label,
            (at_s, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(3, -3 - 9 * j),
            textcoords="offset points",
            fontsize=7,
            color="tab:red",
            va="top",
        )
    top.set_xlim(float(t[0]) if t.size else 0.0, end_s)
    if not math.isfinite(end_s):
        raise ValueError(f"recorder: non-finite time axis end {end_s}")
    return fig


def save_demo_figure(fig: Figure, path: Path) -> None:
    """Write ``fig`` as a PNG at ``path`` (OSError when it cannot be written)."""
    fig.savefig(path, format="png")
