"""Figures of the paper, from drumlig results.

Every function draws on the Axes it is given (``ax=``) or on a new Figure, and returns the
Axes (the panel functions return the Figure). Figures are built on matplotlib's Agg canvas
directly, without pyplot: nothing is ever shown, no global figure state is touched, and a
figure is freed when it goes out of scope. Write one with :func:`save`.

=============================  ==================================================
function                       paper
=============================  ==================================================
:func:`plot_ring_profiles`     Fig. 4 (speed and packing around the pipe, zones)
:func:`plot_section_map`       Fig. 2, Appendix A (velocity field in the section)
:func:`plot_profiles_across`   Figs. 5, 7, 9, 10 (profiles for several runs)
:func:`plot_zone_trend`        Figs. 6, 8 (zone peaks against Fr or beta)
:func:`plot_bed_behaviour`     Fig. 3 (regime map over Fr and beta)
:func:`plot_section_panel`     Appendix A (grid of velocity maps)
=============================  ==================================================
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle
from matplotlib.ticker import NullFormatter

from drumlig.analyse.regime import ZoneMetrics
from drumlig.errors import AnalysisError, ConfigError

__all__ = [
    "plot_renewal",
    "REGIME_STYLE",
    "new_figure",
    "save",
    "plot_ring_profiles",
    "plot_section_map",
    "plot_profiles_across",
    "plot_zone_trend",
    "plot_bed_behaviour",
    "plot_bed_behaviour_panels",
    "plot_section_panel",
    "ratio_label",
]

#: Colour and marker of each regime in :func:`plot_bed_behaviour`.
REGIME_STYLE: dict[str, dict[str, str]] = {
    "MU": {"color": "tab:blue", "marker": "^", "label": "Monoflow-up (MU)"},
    "BF": {"color": "tab:green", "marker": "o", "label": "Biflow (BF)"},
    "MD": {"color": "tab:red", "marker": "v", "label": "Monoflow-down (MD)"},
}
_UNKNOWN_STYLE = {"color": "0.5", "marker": "x", "label": "no call"}
_RATIO_MARKERS = ("o", "s", "D", "P", "X", "*", "h")
_ZONE_COLOURS = {"I": "tab:orange", "II": "tab:cyan", "III": "0.6"}

_QUANTITY_LABELS = {
    "speed_scaled": r"$\langle |v| \rangle / \sqrt{2 g R_d}$",
    "packing": "packing fraction",
    "v_theta": r"$v_\theta$ (m/s)",
}
_SUMMARY_LABELS = {
    "froude": "Fr",
    "rpm": "rpm",
    "beta": r"$\beta = h_0 / R_p$",
    "ratio": r"$R_d / R_p$",
    "zone1_peak": r"zone I peak $v / \sqrt{2 g R_d}$",
    "zone2_peak": r"zone II peak $v / \sqrt{2 g R_d}$",
    "zone1_angle": r"zone I peak angle (deg)",
    "zone2_angle": r"zone II peak angle (deg)",
    "zone3_extent": "zone III extent (deg)",
    "under_share": "under share s",
}


# --------------------------------------------------------------------------- figure helpers


def new_figure(figsize: tuple[float, float] = (6.4, 4.8), **subplots: Any) -> tuple[Figure, Any]:
    """A Figure on the Agg canvas and its Axes (``Figure.subplots(**subplots)``)."""
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(**subplots)


def _axes(ax: Axes | None, figsize: tuple[float, float] = (6.4, 4.8)) -> Axes:
    if ax is None:
        return new_figure(figsize)[1]
    if not isinstance(ax, Axes):
        raise ConfigError(f"ax must be a matplotlib Axes or None, got {type(ax).__name__}")
    return ax


def save(fig_or_ax: Figure | Axes, path: str | Path, *, dpi: int = 150, **kwargs: Any) -> Path:
    """Write the figure holding ``fig_or_ax`` to ``path`` (format from the suffix); returns the path.

    The parent folder is created if missing.
    """
    if not isinstance(fig_or_ax, (Axes, Figure)):
        raise ConfigError(f"save needs a Figure or an Axes, got {type(fig_or_ax).__name__}")
    fig = fig_or_ax.get_figure(root=True)  # the top Figure, also from a SubFigure's Axes
    if fig.canvas is None or not hasattr(fig.canvas, "print_figure"):
        FigureCanvasAgg(fig)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=dpi, **kwargs)
    return p


def ratio_label(ratio: float) -> str:
    """``10/3`` for 3.333..., ``10`` for 10.0: the Rd/Rp values as the paper writes them."""
    fr = Fraction(float(ratio)).limit_denominator(12)
    if abs(float(fr) - float(ratio)) > 1e-6 * max(1.0, abs(float(ratio))):
        return f"{ratio:.3g}"
    return str(fr.numerator) if fr.denominator == 1 else f"{fr.numerator}/{fr.denominator}"


def _need(df: pd.DataFrame, cols: Sequence[str], what: str) -> None:
    if not isinstance(df, pd.DataFrame):
        raise AnalysisError(f"{what} must be a pandas DataFrame, got {type(df).__name__}")
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise AnalysisError(f"{what} lacks column(s) {missing}")


def _bin_spans(df: pd.DataFrame, bins: Sequence[int]) -> list[tuple[float, float]]:
    """Spans on a 0..360 axis covering the given bins, one per contiguous run (split at 360)."""
    chosen = set(int(b) for b in bins)
    spans: list[tuple[float, float]] = []
    order = df.sort_values("theta_lo")
    for b, lo, hi in zip(order["bin"].astype(int), order["theta_lo"].astype(float), order["theta_hi"].astype(float)):
        if b not in chosen:
            continue
        if spans and abs(spans[-1][1] - lo) < 1e-9:
            spans[-1] = (spans[-1][0], hi)
        else:
            spans.append((lo, hi))
    return spans


def _froude_axis(ax: Axes, values: Any) -> None:
    """Log x axis labelled at the Froude numbers present (no crowded minor labels)."""
    ax.set_xscale("log")
    v = np.unique(np.asarray(values, dtype=float))
    v = v[np.isfinite(v) & (v > 0)]
    if 0 < len(v) <= 12:
        ax.set_xticks(v, [f"{x:.3g}" for x in v])
        ax.xaxis.set_minor_formatter(NullFormatter())


def _twin_legend(ax: Axes, twin: Axes, ncol: int) -> None:
    """One legend above ``ax`` for the lines of ``ax`` and of its twin axis."""
    handles, labels = [], []
    for a in (ax, twin):
        h, lbl = a.get_legend_handles_labels()
        handles += h
        labels += lbl
    ax.legend(handles, labels, fontsize="small", loc="lower center", bbox_to_anchor=(0.5, 1.0),
              ncol=min(len(labels), ncol), frameon=False)


def _angle_axis(ax: Axes) -> None:
    ax.set_xlim(0.0, 360.0)
    ax.set_xticks(np.arange(0, 361, 45))
    ax.set_xlabel(r"$\theta$ around the pipe (deg; 90 top, 180 back, 270 bottom)")


# --------------------------------------------------------------------------- ring profiles


def plot_ring_profiles(
    profile: pd.DataFrame,
    ax: Axes | None = None,
    *,
    zones: ZoneMetrics | None = None,
    packing_ax: Axes | None = None,
    label: str | None = None,
    capsize: float = 3.0,
) -> Axes:
    """Scaled speed (left axis) and packing (right, twin axis) around the pipe, with error bars
    from the spread between revolutions (paper Fig. 4).

    With ``zones`` (from :func:`drumlig.analyse.regime.zone_metrics` of the same profile) each zone is
    shaded over its bins (one span per contiguous run, split at 0/360). Returns the speed
    Axes; the packing Axes is ``ax.drumlig_packing_ax``. Empty bins (NaN speed) leave gaps.
    """
    _need(profile, ["theta_mid", "speed_scaled", "packing"], "ring profile")
    ax = _axes(ax)
    df = profile.sort_values("theta_mid")
    theta = df["theta_mid"].to_numpy(float)

    def err(col: str):
        return df[col].to_numpy(float) if col in df.columns else None

    lab = f" ({label})" if label else ""
    ax.errorbar(theta, df["speed_scaled"].to_numpy(float), yerr=err("speed_scaled_std"), color="tab:blue",
                marker="o", ms=4, capsize=capsize, label=f"speed{lab}")
    ax.set_ylabel(_QUANTITY_LABELS["speed_scaled"], color="tab:blue")
    ax.tick_params(axis="y", colors="tab:blue")
    ax.set_ylim(bottom=0.0)

    pax = packing_ax if packing_ax is not None else ax.twinx()
    pax.errorbar(theta, df["packing"].to_numpy(float), yerr=err("packing_std"), color="tab:red",
                 marker="s", ms=4, ls="--", capsize=capsize, label=f"packing{lab}")
    pax.set_ylabel(_QUANTITY_LABELS["packing"], color="tab:red")
    pax.tick_params(axis="y", colors="tab:red")
    pax.set_ylim(bottom=0.0)
    _angle_axis(ax)

    if zones is not None:
        if not isinstance(zones, ZoneMetrics):
            raise ConfigError(f"zones must be a ZoneMetrics, got {type(zones).__name__}")
        if "bin" not in df.columns or "theta_lo" not in df.columns or "theta_hi" not in df.columns:
            raise AnalysisError("zone shading needs the ring profile's bin, theta_lo and theta_hi columns")
        spans = [("I", s) for s in _bin_spans(df, zones.zone1_bins)]
        spans += [("II", s) for s in _bin_spans(df, zones.zone2_bins)]
        spans += [("III", s) for s in _bin_spans(df, zones.zone3_bins)]
        seen: set[str] = set()
        for name, (a, b) in spans:
            ax.axvspan(a, b, color=_ZONE_COLOURS[name], alpha=0.35 if name == "III" else 0.12, lw=0,
                       label=None if name in seen else f"zone {name}", zorder=0)
            seen.add(name)
    _twin_legend(ax, pax, ncol=5)
    ax.drumlig_packing_ax = pax  # type: ignore[attr-defined]
    return ax


def plot_profiles_across(
    profiles: Mapping[Any, pd.DataFrame],
    quantity: str = "speed_scaled",
    ax: Axes | None = None,
    *,
    errorbars: bool = True,
    legend_title: str | None = None,
    capsize: float = 2.0,
) -> Axes:
    """One ring profile curve per label (paper Figs. 5, 7, 9, 10).

    ``profiles`` maps a legend label (e.g. ``"Fr=0.13"`` or a beta value) to a ring profile;
    ``quantity`` is ``"speed_scaled"``, ``"packing"`` or ``"v_theta"``; error bars come from the
    ``<quantity>_std`` column when present and ``errorbars`` is true.
    """
    if quantity not in _QUANTITY_LABELS:
        raise ConfigError(f"quantity must be one of {sorted(_QUANTITY_LABELS)}, got {quantity!r}")
    if not isinstance(profiles, Mapping) or not profiles:
        raise AnalysisError("profiles must be a non-empty mapping label -> ring profile")
    ax = _axes(ax)
    for label, prof in profiles.items():
        _need(prof, ["theta_mid", quantity], f"ring profile {label!r}")
        df = prof.sort_values("theta_mid")
        std = f"{quantity}_std"
        yerr = df[std].to_numpy(float) if errorbars and std in df.columns else None
        ax.errorbar(df["theta_mid"].to_numpy(float), df[quantity].to_numpy(float), yerr=yerr, marker="o",
                    ms=3, capsize=capsize if yerr is not None else 0, label=str(label))
    ax.set_ylabel(_QUANTITY_LABELS[quantity])
    if quantity != "v_theta":
        ax.set_ylim(bottom=0.0)
    else:
        ax.axhline(0.0, color="0.3", lw=0.8)
    _angle_axis(ax)
    ax.legend(title=legend_title, fontsize="small")
    return ax


# --------------------------------------------------------------------------- section maps


def _grid(section_df: pd.DataFrame, cols: Sequence[str]) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Pivot a cell-centre table onto its regular grid: (xs, ys, {col: array (ny, nx)})."""
    xs = np.unique(section_df["x"].to_numpy(float))
    ys = np.unique(section_df["y"].to_numpy(float))
    ix = np.searchsorted(xs, section_df["x"].to_numpy(float))
    iy = np.searchsorted(ys, section_df["y"].to_numpy(float))
    out = {}
    for c in cols:
        g = np.full((len(ys), len(xs)), np.nan)
        g[iy, ix] = section_df[c].to_numpy(float)
        out[c] = g
    return xs, ys, out


def plot_section_map(
    section_df: pd.DataFrame,
    drum_radius: float,
    pipe_radius: float,
    ax: Axes | None = None,
    *,
    kind: str = "quiver",
    min_count: float = 1,
    normalize: bool = False,
    cmap: str = "viridis",
    vmin: float | None = None,
    vmax: float | None = None,
    colorbar: bool = True,
    title: str | None = None,
    surfaces: Mapping[str, tuple[Sequence[float], Sequence[float]]] | None = None,
) -> Axes:
    """Velocity field in the drum cross-section coloured by speed, with the drum and pipe
    circles, equal aspect (paper Fig. 2 and Appendix A).

    ``section_df`` is ``SectionField.to_dataframe()`` (cell centres ``x, y`` in m, ``vx, vy,
    speed`` in m/s, ``count``). Cells with ``count < min_count`` are left out.
    ``kind="quiver"`` draws one arrow per cell (``normalize=True`` draws unit arrows, the speed
    then only in the colour); ``kind="stream"`` draws streamlines on the regular grid.
    ``surfaces`` maps a legend label to the columns ``x`` and heights ``y`` (m) of a free surface
    (the repose fit's, the outline's), drawn as points.
    """
    _need(section_df, ["x", "y", "vx", "vy", "speed", "count"], "section map")
    if kind not in ("quiver", "stream"):
        raise ConfigError(f"kind must be 'quiver' or 'stream', got {kind!r}")
    if not (drum_radius > 0 and 0 < pipe_radius < drum_radius):
        raise ConfigError(f"need 0 < pipe_radius < drum_radius, got {pipe_radius!r}, {drum_radius!r}")
    if surfaces and len(surfaces) > len(_SURFACE_STYLES):
        raise ConfigError(f"at most {len(_SURFACE_STYLES)} surfaces are drawn, got {len(surfaces)}")
    ax = _axes(ax, (6.0, 6.0))
    occupied = section_df[section_df["count"].to_numpy(float) >= min_count]
    occupied = occupied[np.isfinite(occupied[["vx", "vy", "speed"]].to_numpy(float)).all(axis=1)]
    mappable = None
    if len(occupied):
        lo = vmin if vmin is not None else float(occupied["speed"].min())
        hi = vmax if vmax is not None else float(occupied["speed"].max())
        if hi <= lo:
            hi = lo + 1e-12
        if kind == "quiver":
            u = occupied["vx"].to_numpy(float)
            v = occupied["vy"].to_numpy(float)
            if normalize:
                n = np.hypot(u, v)
                n[n == 0] = 1.0
                u, v = u / n, v / n
            mappable = ax.quiver(occupied["x"].to_numpy(float), occupied["y"].to_numpy(float), u, v,
                                 occupied["speed"].to_numpy(float), cmap=cmap, clim=(lo, hi),
                                 angles="xy", pivot="middle")
        else:
            xs, ys, g = _grid(occupied, ["vx", "vy", "speed"])
            if len(xs) < 2 or len(ys) < 2:
                raise AnalysisError("a streamline map needs at least a 2 x 2 grid of occupied cells")
            dx, dy = np.diff(xs), np.diff(ys)
            if not (np.allclose(dx, dx[0], rtol=1e-6) and np.allclose(dy, dy[0], rtol=1e-6)):
                # streamplot needs an evenly spaced grid: re-grid onto the full lattice
                step_x, step_y = float(dx.min()), float(dy.min())
                xs_full = np.arange(xs[0], xs[-1] + 0.5 * step_x, step_x)
                ys_full = np.arange(ys[0], ys[-1] + 0.5 * step_y, step_y)
                full = {c: np.full((len(ys_full), len(xs_full)), np.nan) for c in g}
                ix = np.rint((xs - xs[0]) / step_x).astype(int)
                iy = np.rint((ys - ys[0]) / step_y).astype(int)
                for c in g:
                    full[c][np.ix_(iy, ix)] = g[c]
                xs, ys, g = xs_full, ys_full, full
            speed = np.ma.masked_invalid(g["speed"])
            u = np.ma.masked_invalid(g["vx"])
            v = np.ma.masked_invalid(g["vy"])
            sp = ax.streamplot(xs, ys, u, v, color=speed.filled(np.nan), cmap=cmap,
                               norm=Normalize(lo, hi), density=1.2, linewidth=0.8)
            mappable = sp.lines
        if colorbar:
            ax.figure.colorbar(mappable, ax=ax, label="speed (m/s)", shrink=0.8)
    ax.add_patch(Circle((0.0, 0.0), drum_radius, fill=False, color="k", lw=1.5))
    ax.add_patch(Circle((0.0, 0.0), pipe_radius, fill=True, facecolor="0.8", edgecolor="k", lw=1.2))
    for (label, (x, y)), (marker, colour) in zip((surfaces or {}).items(), _SURFACE_STYLES):
        ax.plot(np.asarray(x, float), np.asarray(y, float), ls="none", marker=marker, ms=4, mfc="none",
                mec=colour, label=label)
    if surfaces:
        ax.legend(loc="lower right", fontsize="small", frameon=True)
    lim = 1.05 * drum_radius
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title)
    return ax


#: Marker and colour of each free surface :func:`plot_section_map` draws, in order.
_SURFACE_STYLES = (("o", "C3"), ("^", "C1"), ("s", "C2"), ("v", "C4"))


def plot_section_panel(
    maps: Mapping[tuple[float, float], pd.DataFrame],
    drum_radius: float,
    *,
    kind: str = "quiver",
    normalize: bool = False,
    shared_scale: bool = True,
    cmap: str = "viridis",
    min_count: float = 1,
    panel_size: float = 2.6,
) -> Figure:
    """Appendix-A grid of velocity maps: one row per beta (highest on top), one column per
    Rd/Rp (ascending); ``maps`` maps ``(beta, ratio)`` to a section table. The pipe radius of
    each panel is ``drum_radius / ratio``. With ``shared_scale`` all panels use one speed colour
    scale and one colour bar. Missing combinations are left blank. Returns the Figure.
    """
    if not isinstance(maps, Mapping) or not maps:
        raise AnalysisError("maps must be a non-empty mapping (beta, ratio) -> section table")
    try:
        keys = [(float(b), float(r)) for b, r in maps]
    except (TypeError, ValueError):
        raise ConfigError("maps keys must be (beta, ratio) pairs of numbers") from None
    betas = sorted({b for b, _ in keys}, reverse=True)
    ratios = sorted({r for _, r in keys})
    fig, axs = new_figure((panel_size * len(ratios) + 1.0, panel_size * len(betas)),
                          nrows=len(betas), ncols=len(ratios), squeeze=False)
    lo = hi = None
    if shared_scale:
        speeds = [df.loc[df["count"] >= min_count, "speed"].to_numpy(float) for df in maps.values()
                  if isinstance(df, pd.DataFrame) and {"speed", "count"} <= set(df.columns)]
        speeds = [s[np.isfinite(s)] for s in speeds]
        allv = np.concatenate(speeds) if speeds else np.array([])
        if allv.size:
            lo, hi = float(allv.min()), float(allv.max())
    lookup = {(float(b), float(r)): df for (b, r), df in maps.items()}
    last = None
    for i, beta in enumerate(betas):
        for j, ratio in enumerate(ratios):
            ax = axs[i, j]
            df = lookup.get((beta, ratio))
            if df is None:
                ax.set_axis_off()
                continue
            plot_section_map(df, drum_radius, drum_radius / ratio, ax=ax, kind=kind, normalize=normalize,
                             cmap=cmap, vmin=lo, vmax=hi, colorbar=not shared_scale, min_count=min_count,
                             title=rf"$\beta$={beta:g}, $R_d/R_p$={ratio_label(ratio)}")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_xlabel("")
            ax.set_ylabel("")
            if ax.collections:
                last = ax.collections[0]
    if shared_scale and last is not None:
        fig.colorbar(last, ax=axs, label="speed (m/s)", shrink=0.6)
    return fig


# --------------------------------------------------------------------------- study summaries


def plot_zone_trend(
    summary_df: pd.DataFrame,
    x: str = "froude",
    y: str = "zone1_peak",
    hue: str | None = "beta",
    ax: Axes | None = None,
    *,
    yerr: str | None = None,
    logx: bool | None = None,
) -> Axes:
    """A zone figure against a control parameter, one line per ``hue`` value (paper Figs. 6, 8).

    ``x`` is ``"froude"``, ``"rpm"``, ``"beta"`` or ``"ratio"``; ``y`` any numeric summary
    column (``zone1_peak``, ``zone2_peak``, ``zone3_extent``, ...); ``hue`` a column to group by,
    or ``None`` for one line; ``yerr`` an optional column of error bars. Rows with a NaN ``y``
    are dropped. ``logx`` defaults to True for ``x="froude"``.
    """
    cols = [x, y] + ([hue] if hue else []) + ([yerr] if yerr else [])
    _need(summary_df, cols, "summary table")
    ax = _axes(ax)
    df = summary_df.dropna(subset=[x, y])
    groups = [(None, df)] if hue is None else list(df.groupby(hue, sort=True))
    for key, grp in groups:
        grp = grp.sort_values(x)
        if hue == "ratio" and key is not None:
            lab = rf"$R_d/R_p$={ratio_label(key)}"
        elif key is not None:
            lab = f"{_SUMMARY_LABELS.get(hue, hue)}={key:g}" if isinstance(key, (int, float)) else f"{hue}={key}"
        else:
            lab = None
        ax.errorbar(grp[x].to_numpy(float), grp[y].to_numpy(float),
                    yerr=grp[yerr].to_numpy(float) if yerr else None, marker="o", ms=4,
                    capsize=2 if yerr else 0, label=lab)
    if logx if logx is not None else x == "froude":
        _froude_axis(ax, df[x])
    ax.set_xlabel(_SUMMARY_LABELS.get(x, x))
    ax.set_ylabel(_SUMMARY_LABELS.get(y, y))
    if hue is not None:
        ax.legend(fontsize="small")
    return ax


def plot_bed_behaviour(
    summary_df: pd.DataFrame,
    ax: Axes | None = None,
    *,
    ratio: float | None = None,
    dodge: float = 0.04,
    logx: bool = True,
) -> Axes:
    """Bed-behaviour diagram (paper Fig. 3): regime over Fr (x) and beta (y).

    The regime sets colour and marker (MU blue up-triangle, BF green circle, MD red
    down-triangle; a missing call grey x); a call marked ``uncertain`` (a column of the summary
    table, see :mod:`drumlig.regime`) is drawn hollow. With several Rd/Rp in the table and no ``ratio``
    chosen, each Rd/Rp gets its own marker edge style -- a marker shape outline drawn around the
    regime marker -- and a small horizontal offset of ``dodge`` decades (log x) so runs at the
    same (Fr, beta) stay visible; ``ratio=`` plots one configuration only (one panel per Rd/Rp
    with :func:`plot_bed_behaviour_panels`).
    """
    _need(summary_df, ["froude", "beta", "regime"], "summary table")
    ax = _axes(ax)
    df = summary_df
    if ratio is not None:
        _need(df, ["ratio"], "summary table")
        df = df[np.isclose(df["ratio"].to_numpy(float), float(ratio))]
        if df.empty:
            raise AnalysisError(f"no run with Rd/Rp = {ratio:g} in the summary table")
    ratios = sorted(df["ratio"].dropna().unique()) if "ratio" in df.columns else [None]
    multi = ratio is None and len(ratios) > 1
    for k, r in enumerate(ratios):
        sub = df if r is None else df[df["ratio"] == r]
        offset = (k - (len(ratios) - 1) / 2.0) * dodge if multi else 0.0
        for regime, style in list(REGIME_STYLE.items()) + [(None, _UNKNOWN_STYLE)]:
            if regime is None:
                sel = ~sub["regime"].isin(list(REGIME_STYLE))
            else:
                sel = sub["regime"] == regime
            pts = sub[sel]
            if pts.empty:
                continue
            fr = pts["froude"].to_numpy(float)
            xs = fr * 10.0 ** offset if logx else fr + offset * (np.nanmax(df["froude"]) - np.nanmin(df["froude"]) or 1.0)
            # an uncertain call (docs/regime.md: margin under its threshold, or criteria disagree)
            # is drawn hollow, so a map shows which boundaries rest on noise
            unsure = (pts["uncertain"].astype(str).str.lower() == "true").to_numpy() if "uncertain" in pts else \
                np.zeros(len(pts), bool)
            ys = pts["beta"].to_numpy(float)
            ax.scatter(xs[~unsure], ys[~unsure], c=style["color"], marker=style["marker"], s=45, zorder=3)
            if unsure.any():
                ax.scatter(xs[unsure], ys[unsure], facecolors="none", edgecolors=style["color"],
                           marker=style["marker"], s=45, lw=1.2, zorder=3)
            if multi:
                ax.scatter(xs, pts["beta"].to_numpy(float), facecolors="none", edgecolors="k", s=130, lw=0.8,
                           marker=_RATIO_MARKERS[k % len(_RATIO_MARKERS)], zorder=2)
    if logx:
        _froude_axis(ax, df["froude"])
    ax.set_xlabel(_SUMMARY_LABELS["froude"])
    ax.set_ylabel(_SUMMARY_LABELS["beta"])
    handles = [Line2D([], [], ls="", color=s["color"], marker=s["marker"], label=s["label"])
               for s in REGIME_STYLE.values()]
    if "uncertain" in df and (df["uncertain"].astype(str).str.lower() == "true").any():
        handles.append(Line2D([], [], ls="", marker="o", mfc="none", mec="k", label="uncertain call (hollow)"))
    if (~df["regime"].isin(list(REGIME_STYLE))).any():
        handles.append(Line2D([], [], ls="", color=_UNKNOWN_STYLE["color"], marker="x", label="no call"))
    if multi:
        handles += [Line2D([], [], ls="", marker=_RATIO_MARKERS[k % len(_RATIO_MARKERS)], mfc="none", mec="k",
                           ms=10, label=rf"$R_d/R_p$={ratio_label(r)}") for k, r in enumerate(ratios)]
    ax.legend(handles=handles, fontsize="small", loc="best")
    if ratio is not None:
        ax.set_title(rf"$R_d/R_p$ = {ratio_label(ratio)}")
    return ax


def plot_bed_behaviour_panels(summary_df: pd.DataFrame, *, panel_size: float = 3.6, logx: bool = True) -> Figure:
    """One :func:`plot_bed_behaviour` panel per Rd/Rp (ascending), sharing the axes; returns the Figure."""
    _need(summary_df, ["froude", "beta", "regime", "ratio"], "summary table")
    ratios = sorted(summary_df["ratio"].dropna().unique())
    if not ratios:
        raise AnalysisError("summary table has no Rd/Rp value")
    fig, axs = new_figure((panel_size * len(ratios), panel_size), ncols=len(ratios), squeeze=False,
                          sharex=True, sharey=True)
    for ax, r in zip(axs[0], ratios):
        plot_bed_behaviour(summary_df, ax=ax, ratio=r, logx=logx)
    return fig


# --------------------------------------------------------------------------- contact renewal


def plot_renewal(table: pd.DataFrame, ax: Axes | None = None, *, title: str | None = None) -> Axes:
    """Penetration-theory h and h_age (left axis, W/(m^2 K)) and mean bin residence (right, log
    axis, s) around the pipe, from :func:`drumlig.analyse.renewal.heat_table`. Bins without visits leave
    gaps. Returns the h Axes; the residence Axes is ``ax.drumlig_residence_ax``."""
    _need(table, ["theta_mid", "h", "residence_mean"], "renewal table")
    ax = _axes(ax)
    df = table.sort_values("theta_mid")
    theta = df["theta_mid"].to_numpy(float)
    ax.plot(theta, df["h"].to_numpy(float), color="tab:orange", marker="o", ms=4,
            label="h, a renewal at every bin entry")
    if "h_age" in df.columns:
        ax.plot(theta, df["h_age"].to_numpy(float), color="tab:brown", marker="^", ms=4,
                label="h_age, a renewal at ring entry")
    ax.set_ylabel(r"$h$ (W m$^{-2}$ K$^{-1}$)", color="tab:orange")
    ax.tick_params(axis="y", colors="tab:orange")
    ax.set_ylim(bottom=0.0)
    rax = ax.twinx()
    res = df["residence_mean"].to_numpy(float)
    rax.plot(theta, np.where(res > 0, res, np.nan), color="tab:purple", marker="s", ms=4, ls="--",
             label="mean bin residence")
    rax.set_yscale("log")
    rax.set_ylabel("mean residence in the bin (s)", color="tab:purple")
    rax.tick_params(axis="y", colors="tab:purple")
    _angle_axis(ax)
    _twin_legend(ax, rax, ncol=3)
    if title:
        ax.figure.suptitle(title, fontsize="medium")
    ax.drumlig_residence_ax = rax  # type: ignore[attr-defined]
    return ax


def plot_heat(log: pd.DataFrame, ring: pd.DataFrame | None = None) -> Figure:
    """A run with heat: the pipe's heat rate and the mean bed temperature over time, and the ring flux per bin.

    ``log`` has ``time`` (s), ``net_heat`` and ``pipe_heat`` (W), ``bed_rise`` (K, the mean bead temperature's rise);
    ``ring`` (optional) has ``theta_centre`` (degrees), ``flux`` and ``flux_std`` (W/m^2).
    """
    _need(log, ["time", "net_heat", "pipe_heat", "bed_rise"], "heat log")
    fig, axes = new_figure((10.0, 3.8) if ring is not None else (6.4, 3.8), ncols=2 if ring is not None else 1)
    ax = axes[0] if ring is not None else axes
    ax.plot(log["time"], log["net_heat"], label="net heat rate into the beads")
    ax.plot(log["time"], log["pipe_heat"], ls="--", label="pipe contacts (one facet a bead)")
    ax.set_xlabel("time since rotation start (s)")
    ax.set_ylabel("heat rate from the pipe (W)")
    twin = ax.twinx()
    twin.plot(log["time"], log["bed_rise"], color="C3", label="mean bed temperature rise")
    twin.set_ylabel("mean bed temperature rise (K)", color="C3")
    ax.legend(loc="best", fontsize="small")
    if ring is not None:
        _need(ring, ["theta_centre", "flux", "flux_std"], "heat ring profile")
        axes[1].errorbar(ring["theta_centre"], ring["flux"], yerr=ring["flux_std"].fillna(0.0), marker="o", capsize=2)
        axes[1].set_ylabel("pipe heat flux per bin (W/m$^2$)")
        _angle_axis(axes[1])
    return fig
