"""Publication figures and animations of simulation results (matplotlib, Agg canvas).

Conventions (the seed paper's): the field points along +z (up) with amplitude
e(t) E0; the arclength s runs from the north pole (s = 0) to the south pole;
vertical marks show the pulse switches of ``Pulse.marks``, with the seed's
symbols: ``×`` pulse end (field off), ``¬`` reversal, ``†`` field reduced.
Quantities are in the model's scales (t in t_c = a C_m / sigma_e, lengths in a,
TMP in E0 a, Maxwell tractions in eps_e eps0 E0^2, the scale of the electric
stress whose dimensionless force on the membrane is beta tau); given a
:class:`jaxves.units.DimensionalSetup`, secondary axes (or labels) show
microseconds/milliseconds/seconds, micrometres, volts and pascals.

Figures are drawn on ``matplotlib.figure.Figure`` objects with an Agg canvas,
so importing this module never changes the pyplot backend, and no function
touches global matplotlib state (styles are applied with ``rc_context``).
Every function accepts ``pulse=`` (the run's Pulse) for the marks and field
states; without it they are read from ``result.level``. ``phase_map_figure``
and ``pulse_phase_maps`` draw the categorical maps of a sweep file
(jaxves.sweep, ``jaxves.io.load_sweep``).
"""
from __future__ import annotations

import json
import os
import shutil
import warnings

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from .io import as_grid

__all__ = [
    "STYLE",
    "field_pulse",
    "field_state",
    "shape_montage",
    "aspect_ratio_vs_time",
    "tmp_along_arclength",
    "stresses_along_arclength",
    "animate",
    "save_all",
    "SEQUENCE_COLOURS",
    "KIND_COLOURS",
    "phase_map_figure",
    "pulse_phase_maps",
]

STYLE = {
    "font.size": 9,
    "axes.labelsize": 9,
    "axes.titlesize": 9,
    "legend.fontsize": 7.5,
    "legend.frameon": False,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "xtick.direction": "in",
    "ytick.direction": "in",
    "axes.spines.top": True,
    "axes.spines.right": True,
    "lines.linewidth": 1.3,
    "mathtext.fontset": "dejavusans",
    "savefig.dpi": 200,
    "figure.dpi": 100,
}

T_LABEL = r"time $t$ (units of $t_c = a C_m/\sigma_e$)"
S_LABEL = r"arclength $s$ from the north pole (units of $a$)"
TMP_LABEL = r"TMP $\phi_m$ (units of $E_0 a$)"
TMP_AMPLITUDE_LABEL = r"TMP amplitude $\mathrm{Re}(\Phi_m \bar\Phi_{pole})/|\Phi_{pole}|$ ($E_0 a$)"
TAU_UNIT = r"(units of $\varepsilon_e\varepsilon_0 E_0^2$)"

# pulse-switch label -> (seed symbol, colour, line style)
MARK_STYLE = {
    "pulse end": ("\u00d7", "black", ":"),
    "reversal": ("\u00ac", "tab:purple", "--"),
    "field reduced": ("\u2020", "tab:orange", "-."),
    "field increased": ("\u2021", "tab:green", "-."),
    "field on": ("", "tab:green", "--"),
}
STATE_COLOUR = {"on": "tab:red", "reversed": "tab:blue", "reduced": "tab:orange", "off": "0.35"}


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------
def _figure(figsize):
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _figure_of(ax, figsize):
    """(figure, axes): those of ``ax``, or a new figure of ``figsize`` with one axes."""
    if ax is not None:
        return ax.figure, ax
    fig = _figure(figsize)
    return fig, fig.add_subplot()


def _style():
    return matplotlib.rc_context(STYLE)


def field_pulse(result, pulse=None):
    """The run's Pulse: ``pulse`` if given, else rebuilt from ``result.level``.

    result.level[i] is the amplitude during step i (ending at result.t[i]);
    a change of level between steps i-1 and i is a switch at result.t[i-1].
    """
    if pulse is not None:
        return pulse
    from .pulses import Pulse

    level = np.asarray(result.level, dtype=float)
    t = np.asarray(result.t, dtype=float)
    if level.size < 2:
        return Pulse(np.zeros(0), level[:1] if level.size else np.ones(1))
    change = np.nonzero(level[2:] != level[1:-1])[0] + 2  # steps with a new level
    return Pulse(t[change - 1], np.concatenate([[level[1]], level[change]]))


def field_state(pulse, t, tol: float = 1e-6):
    """(state, symbol) of the field at time t.

    state is the label of a switch at t ('pulse end', 'reversal', 'field
    reduced', ...) when t is within ``tol`` of one, else 'on', 'off',
    'reversed' (amplitude < 0) or 'reduced' (0 < |amplitude| < 1); symbol is the
    seed's mark for a switch ('×', '¬', '†') or ''.
    """
    for tm, label in pulse.marks():
        if abs(t - tm) <= tol * max(1.0, abs(tm)):
            return label, MARK_STYLE.get(label, ("",))[0]
    e = float(pulse.amplitude(t))
    if e == 0.0:
        return "off", ""
    if e < 0:
        return "reversed", ""
    return ("reduced" if abs(e) < 1.0 else "on"), ""


def _state_text(state: str) -> tuple[str, str]:
    """(text, colour) describing a field state for a shape label."""
    arrows = {"on": "$E$ on \u2191", "reversed": "$E$ reversed \u2193", "reduced": "$E$ reduced \u2191",
              "off": "$E$ off", "pulse end": "pulse end", "reversal": "reversal \u2193",
              "field reduced": "field reduced", "field increased": "field increased", "field on": "$E$ on \u2191"}
    colour = STATE_COLOUR.get(state, MARK_STYLE.get(state, ("", "0.2"))[1])
    return arrows.get(state, state), colour


def _time_unit(dimensional, t_max):
    """(seconds -> unit factor, unit name) for a time axis reaching t_max (dimensionless)."""
    seconds = dimensional.time_to_seconds(max(float(t_max), 1e-30))
    for factor, name in ((1e6, "\u00b5s"), (1e3, "ms"), (1.0, "s")):
        if seconds * factor < 5e3:
            return factor, name
    return 1.0, "s"


def _secondary_time_axis(ax, dimensional, t_max):
    if dimensional is None:
        return None
    factor, name = _time_unit(dimensional, t_max)
    scale = dimensional.t_c * factor
    sec = ax.secondary_xaxis("top", functions=(lambda t: t * scale, lambda x: x / scale))
    sec.set_xlabel(f"time ({name})")
    return sec


def _secondary_y(ax, scale, label):
    sec = ax.secondary_yaxis("right", functions=(lambda y: y * scale, lambda v: v / scale))
    sec.set_ylabel(label)
    return sec


def _stress_scale_pa(dimensional):
    from .units import EPS0

    return dimensional.eps_e * EPS0 * dimensional.E0**2


def _draw_marks(ax, marks, text=True, colour=None, data=()):
    """Vertical lines at [(t, label), ...], labelled (rotated) at the top of the axes, or at the
    bottom where the curves in ``data`` [(t, y), ...] come near the top at that time."""
    lo, hi = ax.get_ylim()
    x_lo, x_hi = ax.get_xlim()
    for tm, label in marks:
        symbol, c, ls = MARK_STYLE.get(label, ("", "0.4", "--"))
        ax.axvline(tm, color=colour or c, ls=ls, lw=0.9, zorder=0.5)
        if not text:
            continue
        near = [np.asarray(y, dtype=float)[np.abs(np.asarray(t, dtype=float) - tm) <= 0.04 * (x_hi - x_lo)]
                for t, y in data]
        near = np.concatenate(near) if near else np.zeros(0)
        frac = (near[np.isfinite(near)] - lo) / (hi - lo) if hi > lo else np.zeros(0)
        top = frac.size == 0 or 1.0 - frac.max() >= frac.min()  # the side with more room
        ax.annotate(f"{symbol} {label}".strip(), xy=(tm, 1.0 if top else 0.0), xycoords=("data", "axes fraction"),
                    xytext=(-2, -3 if top else 3), textcoords="offset points", rotation=90, ha="right",
                    va="top" if top else "bottom", fontsize=6.5, color=colour or c)


def _default_times(result):
    meta = result.metadata if isinstance(result.metadata, dict) else {}
    if meta.get("shape_times"):
        return [float(t) for t in meta["shape_times"]]
    name = meta.get("preset")
    if name:
        from . import presets

        try:
            return list(presets.get(name).shape_times)
        except KeyError:
            pass
    t_last = float(np.asarray(result.frame_t)[-1])
    return list(np.linspace(0.0, t_last, 6))


def _frames_for(result, times):
    """Sorted unique frame indices nearest to ``times`` (times past the last frame are dropped)."""
    frame_t = np.asarray(result.frame_t, dtype=float)
    times = _default_times(result) if times is None else [float(t) for t in np.atleast_1d(times)]
    spacing = float(np.min(np.diff(frame_t))) if frame_t.size > 1 else 0.0
    out = []
    for t in times:
        if t > frame_t[-1] + 0.5 * spacing + 1e-9 or t < frame_t[0] - 0.5 * spacing - 1e-9:
            continue
        i = result.frame_index(t)
        if i not in out:
            out.append(i)
    if not out:
        out = [len(frame_t) - 1]
    return sorted(out, key=lambda i: frame_t[i])


def _fmt_t(t):
    return f"{t:.4g}"


class _Fine:
    """Spectral interpolation of saved frames onto a fine grid of m + 1 points."""

    def __init__(self, n: int, m: int | None = None):
        from . import spectral

        m = max(256, 8 * n) if m is None else m
        alpha = np.pi * np.arange(m + 1) / m
        self.odd = spectral.interpolation_matrix(n, alpha, odd=True)
        self.even = spectral.interpolation_matrix(n, alpha, odd=False)

    def curve(self, shape):
        r = self.odd @ np.asarray(shape[0], dtype=float)
        r[0] = r[-1] = 0.0
        return r, self.even @ np.asarray(shape[1], dtype=float)

    def field(self, f):
        return self.even @ np.asarray(f, dtype=float)

    def arclength(self, r, z):
        return np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(r), np.diff(z)))])


def _fine_for(result):
    return _Fine(np.shape(result.shapes)[-1] - 1)


def _selected_frames(result, times, pulse):
    """(pulse, frame indices nearest to times, frame times, fine-curve sampler) for a figure of frames."""
    return field_pulse(result, pulse), _frames_for(result, times), np.asarray(result.frame_t, dtype=float), \
        _fine_for(result)


def _closed_outline(r, z):
    """Full meridian cross-section: the curve at +r, then back along -r."""
    return np.concatenate([r, -r[::-1]]), np.concatenate([z, z[::-1]])


def _time_colours(k):
    import matplotlib.cm as cm

    cmap = matplotlib.colormaps["viridis"] if hasattr(matplotlib, "colormaps") else cm.get_cmap("viridis")
    return [cmap(x) for x in (np.linspace(0.0, 0.88, k) if k > 1 else [0.0])]


def _time_legend_label(t, pulse, dimensional=None, t_max=None):
    state, symbol = field_state(pulse, t)
    label = f"$t = {_fmt_t(t)}$" + (f"$^{{{symbol}}}$" if symbol else "")
    if dimensional is not None:
        factor, name = _time_unit(dimensional, t_max if t_max is not None else t)
        label += f" ({dimensional.time_to_seconds(t) * factor:.3g} {name})"
    return label


def _free_corner(ax, curves, size=(0.33, 0.32)):
    """Axes-fraction box [x, y, w, h] for an inset in the corner that the curves leave free.

    Tries the four corners (with room for the inset's tick labels); if every one
    is crossed by a curve, raises the upper y-limit to make a free band at the
    top right."""
    lo, hi = ax.get_ylim()
    x_lo, x_hi = ax.get_xlim()
    w, h = size
    pts = [np.column_stack([(np.asarray(x, float) - x_lo) / (x_hi - x_lo), (np.asarray(y, float) - lo) / (hi - lo)])
           for x, y in curves]
    pts = np.concatenate(pts) if pts else np.zeros((0, 2))
    corners = [(0.97 - w, 0.97 - h), (0.13, 0.97 - h), (0.97 - w, 0.14), (0.13, 0.14)]  # UR, UL, LR, LL
    for x0, y0 in corners:
        inside = ((pts[:, 0] > x0 - 0.1) & (pts[:, 0] < x0 + w + 0.02)
                  & (pts[:, 1] > y0 - 0.13) & (pts[:, 1] < y0 + h + 0.02))
        if not inside.any():
            return [x0, y0, w, h]
    top = float(np.max(pts[:, 1])) if pts.size else 0.0
    # curves end at axes fraction `top`; stretch so that they stay below the inset's labels
    new_hi = lo + (hi - lo) * top / (0.97 - h - 0.14)
    ax.set_ylim(lo, max(hi, new_hi))
    return [0.97 - w, 0.97 - h, w, h]


def _legend_above(fig, ax, title, count):
    """The time legend above the axes, headed by the figure's title."""
    ncol = count if count <= 4 else -(-count // 2)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside upper left", ncol=ncol, title=title,
               title_fontsize=STYLE["axes.titlesize"], alignment="left", handlelength=1.5, columnspacing=1.0)


def _symbol_note(symbols):
    names = {"\u00d7": "pulse end", "\u00ac": "reversal", "\u2020": "field reduced", "\u2021": "field increased"}
    used = [s for s in ("\u00d7", "\u00ac", "\u2020", "\u2021") if s in symbols]
    return ", ".join(f"{s} {names[s]}" for s in used)


# --------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------
def shape_montage(result, times=None, ax=None, *, pulse=None, dimensional=None, title=None):
    """Meridian cross-sections of the vesicle at ``times``, side by side.

    Each shape is drawn in full (r mirrored to -r), in equal aspect, centred on
    its own symmetry axis; the x-axis ticks give the time of each shape (with
    the seed's × ¬ † marks at pulse switches) and the text above each shape the
    field state. ``times`` defaults to result.metadata['shape_times'] or the
    preset's shape_times.

    Returns: the matplotlib Figure.
    """
    pulse, idx, frame_t, fine = _selected_frames(result, times, pulse)
    curves = [fine.curve(np.asarray(result.shapes[i])) for i in idx]
    half_width = max(float(np.max(r)) for r, _ in curves)
    z_top = max(float(np.max(z)) for _, z in curves)
    z_bot = min(float(np.min(z)) for _, z in curves)
    spacing = 2 * half_width + 0.5
    with _style():
        if ax is None:
            height = 2.6 if dimensional is None else 2.8
            scale = (height - 1.0) / (z_top - z_bot + 0.8)  # inches per unit length (equal aspect)
            fig = _figure((max(3.4, scale * spacing * len(idx) + 0.8), height))
            ax = fig.add_subplot()
        else:
            fig = ax.figure
        labels, symbols = [], []
        for k, (i, (r, z)) in enumerate(zip(idx, curves)):
            x0 = k * spacing
            xs, zs = _closed_outline(r, z)
            ax.fill(xs + x0, zs, facecolor="#cfe0f3", edgecolor="#1f4e8c", lw=1.1, zorder=2)
            ax.plot([x0, x0], [float(np.min(z)) - 0.12, float(np.max(z)) + 0.12], color="0.6", lw=0.5,
                    ls=(0, (4, 2, 1, 2)), zorder=1)
            t = float(frame_t[i])
            state, symbol = field_state(pulse, t)
            symbols.append(symbol)
            text, colour = _state_text(state)
            ax.text(x0, z_top + 0.18, text, ha="center", va="bottom", fontsize=6.5, color=colour)
            label = _fmt_t(t) + symbol
            if dimensional is not None:
                factor, name = _time_unit(dimensional, frame_t[-1])
                label += f"\n({dimensional.time_to_seconds(t) * factor:.3g} {name})"
            labels.append(label)
        ax.set_xticks([k * spacing for k in range(len(idx))], labels)
        ax.set_xlim(-0.5 * spacing, (len(idx) - 0.5) * spacing)
        ax.set_ylim(z_bot - 0.25, z_top + 0.55)
        ax.set_aspect("equal")
        ax.set_xlabel(T_LABEL)
        ax.set_ylabel(r"$z$ (units of $a$)")
        ax.tick_params(axis="x", length=0)
        for side in ("top", "right"):
            ax.spines[side].set_visible(False)
        note = _symbol_note(symbols)
        extra = [r"field $e(t)E_0$ along $+z$", "cross-sections to scale (r mirrored to $-r$)"]
        if note:
            extra.append(note)
        ax.set_title(title or f"{pulse.describe()}: shapes, sequence {result.sequence}", loc="left")
        ax.set_title("; ".join(extra), loc="right", fontsize=6, color="0.35")
    return fig


def aspect_ratio_vs_time(results, ax=None, marks="auto", *, pulses=None, dimensional=None,
                         pole_ratio="auto", title=None):
    """Aspect ratio (max z - min z)/(2 max r) against time for several runs.

    Arguments:
        results: {label: Result} (or a single Result).
        marks: 'auto' (each run's pulse switches; shared ones drawn once and
            labelled), a list [(time, label), ...], or None for no marks.
        pulses: {label: Pulse} for the automatic marks (default: read from each
            result's level).
        pole_ratio: also draw the pole-to-pole ratio (dashed) where it differs
            from the aspect ratio by more than 1e-3 (dimpled poles); 'auto'
            does so for a single run, True/False force it.
    Returns: the matplotlib Figure.
    """
    if not isinstance(results, dict):
        results = {"": results}
    pulses = pulses or {}
    with _style():
        fig, ax = _figure_of(ax, (5.0, 3.2))
        t_max = 0.0
        lines = {}
        show_pole = (len(results) == 1) if pole_ratio == "auto" else bool(pole_ratio)
        for k, (label, res) in enumerate(results.items()):
            t = np.asarray(res.t, dtype=float)
            ar = np.asarray(res.aspect_ratio, dtype=float)
            name = label or f"{field_pulse(res, pulses.get(label)).describe()} ({res.sequence})"
            (line,) = ax.plot(t, ar, color=f"C{k % 10}", label=name, zorder=3)
            lines[label] = line.get_color()
            pr = np.asarray(res.pole_ratio, dtype=float)
            if show_pole and np.nanmax(np.abs(pr - ar)) > 1e-3:
                ax.plot(t, pr, color=line.get_color(), ls="--", lw=0.9, zorder=2,
                        label=(name + ": " if len(results) > 1 else "") + "pole-to-pole length / diameter")
            t_max = max(t_max, float(t[-1]) if t.size else 0.0)
        ax.axhline(1.0, color="0.5", lw=0.8, zorder=1)
        ax.set_xlim(0.0, t_max if t_max > 0 else 1.0)
        ax.annotate("prolate", xy=(1.0, 1.0), xycoords=("axes fraction", "data"), xytext=(-3, 3),
                    textcoords="offset points", ha="right", va="bottom", fontsize=7, color="0.4")
        ax.annotate("oblate", xy=(1.0, 1.0), xycoords=("axes fraction", "data"), xytext=(-3, -3),
                    textcoords="offset points", ha="right", va="top", fontsize=7, color="0.4")
        if marks == "auto":
            per_run = {lab: field_pulse(res, pulses.get(lab)).marks(float(np.asarray(res.t)[-1]))
                       for lab, res in results.items()}
            unique = sorted({m for ms in per_run.values() for m in ms})
            data = [(res.t, res.aspect_ratio) for res in results.values()]
            _draw_marks(ax, unique, text=True, data=data)
            if len(per_run) > 1:  # which runs each switch belongs to: a triangle in the run's colour
                from matplotlib.transforms import blended_transform_factory, offset_copy

                base = blended_transform_factory(ax.transData, ax.transAxes)
                for m in unique:
                    owners = [lab for lab, ms in per_run.items() if m in ms]
                    for j, lab in enumerate(owners):
                        shift = offset_copy(base, fig=fig, x=5.0 * (j - 0.5 * (len(owners) - 1)), y=4.0,
                                            units="points")
                        ax.plot([m[0]], [1.0], marker="v", ms=5, color=lines[lab], transform=shift,
                                clip_on=False, zorder=4)
        elif marks:
            _draw_marks(ax, list(marks), data=[(res.t, res.aspect_ratio) for res in results.values()])
        ax.set_xlabel(T_LABEL)
        ax.set_ylabel(r"aspect ratio $(z_{\max}-z_{\min})/(2r_{\max})$")
        _secondary_time_axis(ax, dimensional, t_max)
        ax.legend(loc="best")
        if title:
            ax.set_title(title, loc="left")
    return fig


def tmp_along_arclength(result, times=None, *, ax=None, pulse=None, dimensional=None, title=None):
    """Transmembrane potential phi_m(s) along the arclength at ``times`` (with the averaged AC field
    model its amplitude, in phase with the north pole), with the north-pole TMP against time as
    an inset (marks at the pulse switches, dots at the selected times).

    Returns: the matplotlib Figure.
    """
    averaged = getattr(result, "metadata", {}).get("field_model") == "averaged"
    pulse = field_pulse(result, pulse)
    return _along_arclength(
        result, times, pulse, ax, dimensional, title or f"{pulse.describe()}: transmembrane potential",
        node_field=result.tmp, transform=lambda f: f, ylabel=TMP_AMPLITUDE_LABEL if averaged else TMP_LABEL,
        pole=(np.asarray(result.t, dtype=float), np.asarray(result.tmp_pole, dtype=float)),
        pole_label=r"$\phi_m$ at north pole", right_axis=(dimensional.potential_scale, "TMP (V)") if dimensional else None)


def pores_along_arclength(result, times=None, *, ax=None, pulse=None, dimensional=None, title=None):
    """Pore density N(s) along the arclength at ``times`` (``jaxves.poration``; log scale), in pores
    per um^2 (N0 exp(log_pores), N0 from the run's metadata), with the north-pole density against
    time as an inset.

    Returns: the matplotlib Figure.
    """
    meta = getattr(result, "metadata", {}) or {}
    per_um2 = float(meta.get("poration", {}).get("resting_density", np.nan)) * 1e-12
    pulse = field_pulse(result, pulse)
    log_pores = np.asarray(result.log_pores, dtype=float)
    return _along_arclength(
        result, times, pulse, ax, dimensional, title or f"{pulse.describe()}: pore density",
        node_field=log_pores, transform=lambda f: per_um2 * np.exp(f), ylabel=r"pore density $N$ ($\mu$m$^{-2}$)",
        pole=(np.asarray(result.frame_t, dtype=float), per_um2 * np.exp(log_pores[:, 0])),
        pole_label=r"$N$ at north pole", log=True)


def _along_arclength(result, times, pulse, ax, dimensional, title, *, node_field, transform, ylabel, pole,
                     pole_label, log=False, right_axis=None):
    """A node field along the arclength at the frames nearest ``times`` (``transform`` of its fine
    interpolant), with the pole series (t, y) as an inset; the body of the *_along_arclength figures."""
    _, idx, frame_t, fine = _selected_frames(result, times, pulse)
    colours = _time_colours(len(idx))
    with _style():
        fig, ax = _figure_of(ax, (5.0, 3.6))
        s_max = 0.0
        curves = []
        for c, i in zip(colours, idx):
            r, z = fine.curve(np.asarray(result.shapes[i]))
            s = fine.arclength(r, z)
            s_max = max(s_max, float(s[-1]))
            curves.append((s, transform(fine.field(node_field[i]))))
            ax.plot(*curves[-1], color=c, label=_time_legend_label(float(frame_t[i]), pulse, dimensional, frame_t[-1]))
        if log:
            ax.set_yscale("log")
        else:
            ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
            lo, hi = ax.get_ylim()
            ax.set_ylim(lo, hi + 0.1 * (hi - lo))
        ax.set_xlim(0.0, s_max)
        ax.set_xlabel(S_LABEL)
        ax.set_ylabel(ylabel)
        inset_box = _free_corner(ax, curves)
        _legend_above(fig, ax, title, len(idx))
        if right_axis is not None:
            _secondary_y(ax, *right_axis)
        if dimensional is not None:
            sec = ax.secondary_xaxis("top", functions=(lambda s: s * dimensional.a * 1e6,
                                                       lambda x: x / (dimensional.a * 1e6)))
            sec.set_xlabel(r"arclength ($\mu$m)")
        ins = ax.inset_axes(inset_box)
        t, y = pole
        if log:
            ins.set_yscale("log")
        else:
            ins.axhline(0.0, color="0.7", lw=0.5, zorder=0)
        ins.plot(t, y, color="k", lw=1.0)
        _draw_marks(ins, pulse.marks(float(t[-1])), text=False)
        at = [int(np.argmin(np.abs(t - frame_t[i]))) for i in idx]
        ins.scatter(t[at], y[at], c=colours, s=12, zorder=3)
        ins.set_xlim(0.0, float(t[-1]) if t[-1] > 0 else 1.0)
        ins.set_xlabel("$t$ ($t_c$)", fontsize=7, labelpad=1)
        ins.set_ylabel(pole_label, fontsize=7, labelpad=1)
        ins.tick_params(labelsize=6.5)
    return fig


def field_waveform(pulse, t_end, *, ax=None, dimensional=None, title=None, points_per_scale=24):
    """The applied field e(t) of ``pulse`` on [0, t_end] (a piecewise-constant pulse, an AC burst, a
    decay, a sampled record, their sums and products), with the envelope of an AC carrier
    (``waveforms.split_carrier``) dashed and the switch marks; laboratory units on the
    secondary axes with ``dimensional``.

    Returns: the matplotlib Figure.
    """
    from .waveforms import split_carrier

    t_end = float(t_end)
    scale = float(getattr(pulse, "time_scale", np.inf))
    count = int(min(200_000, max(2001, points_per_scale * t_end / scale if np.isfinite(scale) else 0)))
    t = np.linspace(0.0, t_end, count)
    with _style():
        fig, ax = _figure_of(ax, (5.0, 2.8))
        ax.plot(t, np.asarray(pulse.amplitude(t)), color="k", lw=0.8, label="$e(t)$")
        try:
            envelope, _ = split_carrier(pulse)
        except (ValueError, AttributeError):
            envelope = None
        if envelope is not None:
            env = np.abs(np.asarray(envelope.amplitude(t)))
            ax.plot(t, env, color="C3", ls="--", lw=1.0, label="envelope")
            ax.plot(t, -env, color="C3", ls="--", lw=1.0)
            ax.legend(fontsize=7, loc="upper right")
        ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
        ax.set_xlim(0.0, t_end)
        ax.set_xlabel(T_LABEL)
        ax.set_ylabel(r"field $e(t)$ (units of $E_0$)")
        _draw_marks(ax, pulse.marks(t_end) if hasattr(pulse, "marks") else [])
        if dimensional is not None:
            _secondary_time_axis(ax, dimensional, t_end)
            _secondary_y(ax, dimensional.E0 * 1e-5, "field (kV/cm)")
        ax.set_title(title or f"{pulse.describe()}: applied field", loc="left")
    return fig


def stresses_along_arclength(result, times=None, *, pulse=None, dimensional=None, title=None):
    """Normal (top) and tangential (bottom) Maxwell tractions along the arclength at ``times``.

    tau_t is the component along the tangent pointing from the north to the
    south pole; tau_n > 0 pulls the membrane outward.

    Returns: the matplotlib Figure.
    """
    pulse, idx, frame_t, fine = _selected_frames(result, times, pulse)
    colours = _time_colours(len(idx))
    with _style():
        fig = _figure((5.0, 4.6))
        ax_n, ax_t = fig.subplots(2, 1, sharex=True)
        s_max = 0.0
        for c, i in zip(colours, idx):
            r, z = fine.curve(np.asarray(result.shapes[i]))
            s = fine.arclength(r, z)
            s_max = max(s_max, float(s[-1]))
            label = _time_legend_label(float(frame_t[i]), pulse, dimensional, frame_t[-1])
            ax_n.plot(s, fine.field(result.tau_n[i]), color=c, label=label)
            ax_t.plot(s, fine.field(result.tau_t[i]), color=c)
        for ax in (ax_n, ax_t):
            ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
            ax.set_xlim(0.0, s_max)
        ax_n.set_ylabel("normal stress $\\tau_n$\n" + TAU_UNIT)
        ax_t.set_ylabel("tangential stress $\\tau_t$\n" + TAU_UNIT)
        ax_t.set_xlabel(S_LABEL)
        _legend_above(fig, ax_n, title or f"{pulse.describe()}: Maxwell stresses on the membrane", len(idx))
        if dimensional is not None:
            scale = _stress_scale_pa(dimensional)
            _secondary_y(ax_n, scale, r"$\tau_n$ (Pa)")
            _secondary_y(ax_t, scale, r"$\tau_t$ (Pa)")
    return fig


def animate(result, path, fps=20, *, pulse=None, dimensional=None, max_frames=200, dpi=90, title=None):
    """Animation of the shape evolution with time and field state.

    Top: the meridian cross-section (initial shape dashed); bottom: the aspect
    ratio against time with a cursor. Written as GIF (through pillow) unless
    ``path`` ends in .mp4 and ffmpeg is on PATH; an .mp4 request without
    ffmpeg writes a GIF next to it instead (with a warning).

    Returns: the path written.
    """
    path = os.fspath(path)
    use_mp4 = path.lower().endswith(".mp4")
    if use_mp4 and shutil.which("ffmpeg") is None:
        warnings.warn("ffmpeg is not on PATH: writing a GIF instead of MP4")
        path = os.path.splitext(path)[0] + ".gif"
        use_mp4 = False
    pulse = field_pulse(result, pulse)
    frame_t = np.asarray(result.frame_t, dtype=float)
    n_frames = frame_t.size
    chosen = np.unique(np.linspace(0, n_frames - 1, min(n_frames, max_frames)).round().astype(int))
    fine = _Fine(np.shape(result.shapes)[-1] - 1, m=256)
    curves = [fine.curve(np.asarray(result.shapes[i])) for i in chosen]
    r_max = max(float(np.max(r)) for r, _ in curves)
    z_max = max(float(np.max(np.abs(z))) for _, z in curves)
    t = np.asarray(result.t, dtype=float)
    ar = np.asarray(result.aspect_ratio, dtype=float)
    with _style():
        fig = Figure(figsize=(4.0, 5.0), dpi=dpi, layout="constrained")
        canvas = FigureCanvasAgg(fig)
        ax, ax_ar = fig.subplots(2, 1, height_ratios=[3.0, 1.2])
        x0, z0 = _closed_outline(*curves[0])
        ax.axvline(0.0, color="0.7", lw=0.5, ls=(0, (4, 2, 1, 2)))
        lim = 1.08 * max(r_max, z_max) + 0.1
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel(r"$r$ (units of $a$)")
        ax.set_ylabel(r"$z$ (units of $a$)")
        ax.set_title(title or f"{pulse.describe()}  (sequence {result.sequence})", loc="left")
        ax.text(0.02, 0.02, f"dashed: $t = {_fmt_t(frame_t[chosen[0]])}$; field along $+z$",
                transform=ax.transAxes, fontsize=6.5, color="0.4")
        ax_ar.plot(t, ar, color="C0", lw=1.0)
        ax_ar.axhline(1.0, color="0.5", lw=0.6)
        _draw_marks(ax_ar, pulse.marks(float(t[-1])), text=False)
        ax_ar.set_xlim(0.0, float(t[-1]) if t[-1] > 0 else 1.0)
        ax_ar.set_xlabel(r"$t$ (units of $t_c$)")
        ax_ar.set_ylabel("aspect ratio")
        # animated artists are left out of the full draw and blitted onto its copy
        patch = ax.fill(x0, z0, facecolor="#cfe0f3", edgecolor="#1f4e8c", lw=1.4, animated=True)[0]
        (initial,) = ax.plot(x0, z0, color="0.45", ls="--", lw=0.8, animated=True)
        time_text = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", ha="left", fontsize=8,
                            animated=True)
        state_text = ax.text(0.98, 0.98, "", transform=ax.transAxes, va="top", ha="right", fontsize=8,
                             animated=True)
        cursor = ax_ar.axvline(0.0, color="tab:red", lw=1.0, animated=True)
        (dot,) = ax_ar.plot([t[0]], [ar[0]], "o", color="tab:red", ms=4, animated=True)
        unit = _time_unit(dimensional, frame_t[-1]) if dimensional is not None else None
        canvas.draw()
        fig.set_layout_engine("none")  # keep the layout of the first draw
        background = canvas.copy_from_bbox(fig.bbox)

        def render(k):
            i = chosen[k]
            xs, zs = _closed_outline(*curves[k])
            patch.set_xy(np.column_stack([xs, zs]))
            ti = float(frame_t[i])
            label = f"$t = {ti:.2f}\\,t_c$"
            if unit is not None:
                label += f" ({dimensional.time_to_seconds(ti) * unit[0]:.3g} {unit[1]})"
            time_text.set_text(label)
            state, _ = field_state(pulse, ti)
            text, colour = _state_text(state)
            state_text.set_text(text)
            state_text.set_color(colour)
            cursor.set_xdata([ti, ti])
            j = int(np.argmin(np.abs(t - ti)))
            dot.set_data([t[j]], [ar[j]])
            canvas.restore_region(background)
            for artist in (patch, initial, time_text, state_text, cursor, dot):
                artist.axes.draw_artist(artist)
            return np.array(canvas.buffer_rgba())[..., :3]

        frames = [render(k) for k in range(len(chosen))]
    tmp = path + (".tmp.mp4" if use_mp4 else ".tmp.gif")
    try:
        if use_mp4:
            _write_mp4(frames, tmp, fps)
        else:
            _write_gif(frames, tmp, fps)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _write_gif(frames, path, fps):
    from PIL import Image

    images = [Image.fromarray(f).quantize(colors=64, method=Image.Quantize.FASTOCTREE) for f in frames]
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:],
                   duration=max(1, int(round(1000 / fps))), loop=0, optimize=False)


def _write_mp4(frames, path, fps):
    import subprocess

    h, w = frames[0].shape[:2]
    cmd = ["ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
           "-r", str(fps), "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p",
           "-f", "mp4", path]
    proc = subprocess.run(cmd, input=b"".join(np.ascontiguousarray(f).tobytes() for f in frames),
                          capture_output=True)
    if proc.returncode != 0:
        raise RuntimeError(f"ffmpeg failed: {proc.stderr.decode(errors='replace').strip()}")


def _savefig(fig, path, dpi=200):
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=dpi, format="png", bbox_inches="tight", pad_inches=0.04)
    os.replace(tmp, path)
    return path


def save_all(result, out_dir, name, *, pulse=None, dimensional=None, times=None, animation=True, dpi=200,
             title=None):
    """Write every figure of one run into ``out_dir``.

    Files: <name>_shapes.png, <name>_aspect_ratio.png, <name>_tmp.png,
    <name>_stresses.png, <name>_field.png (e(t)), <name>_pores.png (with poration) and
    (animation=True) <name>_shapes.gif.
    Returns: {kind: path}.
    """
    os.makedirs(out_dir, exist_ok=True)
    stem = os.path.join(out_dir, name)
    prefix = f"{title}: " if title else ""
    pulse = field_pulse(result, pulse)
    out = {}
    figs = {
        "shapes": lambda: shape_montage(result, times, pulse=pulse, dimensional=dimensional,
                                        title=f"{prefix}{pulse.describe()}, sequence {result.sequence}"),
        "aspect_ratio": lambda: aspect_ratio_vs_time({f"{prefix}{pulse.describe()} ({result.sequence})": result},
                                                     pulses={f"{prefix}{pulse.describe()} ({result.sequence})": pulse},
                                                     dimensional=dimensional),
        "tmp": lambda: tmp_along_arclength(result, times, pulse=pulse, dimensional=dimensional,
                                           title=f"{prefix}{pulse.describe()}: transmembrane potential"),
        "stresses": lambda: stresses_along_arclength(result, times, pulse=pulse, dimensional=dimensional,
                                                     title=f"{prefix}{pulse.describe()}: Maxwell stresses"),
        "field": lambda: field_waveform(pulse, float(np.asarray(result.t)[-1]), dimensional=dimensional,
                                        title=f"{prefix}{pulse.describe()}: applied field"),
    }
    if "poration" in result.metadata:
        figs["pores"] = lambda: pores_along_arclength(result, times, pulse=pulse, dimensional=dimensional,
                                                      title=f"{prefix}{pulse.describe()}: pore density")
    for kind, make in figs.items():
        out[kind] = _savefig(make(), f"{stem}_{kind}.png", dpi)
    if animation:
        out["animation"] = animate(result, f"{stem}_shapes.gif", pulse=pulse, dimensional=dimensional,
                                   title=f"{prefix}{pulse.describe()}")
    return out



# --------------------------------------------------------------------------
# phase maps of sweeps
# --------------------------------------------------------------------------
SEQUENCE_COLOURS = {
    "P": "#4c72b0", "PO": "#dd8452", "POP": "#55a868", "POPO": "#c44e52", "POPOP": "#8172b3",
    "POPOPO": "#937860", "O": "#da8bc3", "OP": "#8c8c8c", "failed": "#000000", "converged stop": "#bcbd22",
}
KIND_COLOURS = {"prolate": "#4c72b0", "oblate": "#dd8452", "failed": "#000000", "converged stop": "#bcbd22"}


def fit_figure(report, measurement, path, *, curve=None, title=None, dpi=200):
    """Data against the fitted model (with error bars of the noise level) and the residuals below, for a
    ``jaxves.inference.FitReport``; ``curve``: (times [s], values) of the fitted run on a fine grid."""
    from .inference import FREE, SIGNALS

    unit, label = SIGNALS[measurement.signal]
    t = np.asarray(measurement.times)
    scale, t_unit = (1e3, "ms") if t[-1] < 10 else (1.0, "s")
    with _style():
        fig = _figure((6.4, 5.2))
        top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
        top.errorbar(t * scale, measurement.values, yerr=report.noise, fmt="o", ms=2.5, lw=0.6, color="0.35",
                     label="data" + (" (noise estimated)" if report.noise_estimated else ""))
        if curve is not None:
            top.plot(np.asarray(curve[0]) * scale, curve[1], color="C0", lw=1.4, label="fitted model")
        else:
            top.plot(t * scale, report.model, color="C0", lw=1.4, label="fitted model")
        fitted = ", ".join(f"{n} = {v:.4g} +- {s:.2g} {FREE[n]}" for n, (v, s) in report.estimates.items())
        top.set_ylabel(label + ("" if unit == "1" else f" [{unit}]"))
        top.set_title(title or fitted, fontsize=8)
        top.legend(loc="best", fontsize=8)
        bottom.axhline(0.0, color="0.5", lw=0.8)
        bottom.plot(t * scale, report.residuals, "o", ms=2.5, color="C3")
        bottom.set_ylabel("data - model")
        bottom.set_xlabel(f"t [{t_unit}]")
        return _savefig(fig, path, dpi)


def _categories(g, var: str):
    """Category of every member: ``var`` ('failed' where status != 0, 'not computed' where done != 1)."""
    cats = np.asarray(g[var].values, dtype=object)
    cats = np.where(np.asarray(g["status"].values) != 0, "failed", cats)
    return np.where(np.asarray(g["done"].values) == 1, cats, "not computed").astype(object)


def _edges(c):
    """Cell edges around the centres ``c`` (half-way between neighbours, mirrored at the ends)."""
    c = np.asarray(c, dtype=float)
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


def phase_map_figure(ds, var: str = "sequence", x: str | None = None, y: str | None = None, *,
                     x_scale: float = 1.0, x_label: str | None = None, y_label: str | None = None,
                     title: str | None = None, ax=None):
    """Categorical map of ``var`` ('sequence', 'sequence_pole' or 'final_kind') over a 2-D product sweep.

    x, y: grid names on the axes (default: the second and the first grid name);
    x_scale divides the x values (e.g. t_m to plot width / t_m). Failed members
    are drawn black, members not computed yet white. Returns the matplotlib
    Axes (on a new Figure unless ``ax`` is given).
    """
    names = json.loads(ds.attrs["grid_names"])
    if len(names) != 2:
        raise ValueError(f"phase_map_figure needs a 2-D product sweep, got grid {names}")
    y = names[0] if y is None else y
    x = names[1] if x is None else x
    g = as_grid(ds).transpose(y, x, ...)
    cats = _categories(g, var)
    palette = dict(KIND_COLOURS if var == "final_kind" else SEQUENCE_COLOURS, **{"not computed": "#ffffff"})
    present = sorted(set(cats.ravel()), key=lambda c: (c == "failed", c == "not computed", len(c), c))
    for k, c in enumerate(c for c in present if c not in palette):
        palette[c] = matplotlib.colormaps["tab20"](k % 20)
    codes = np.vectorize({c: i for i, c in enumerate(present)}.get)(cats).astype(float)
    with _style():
        if ax is None:
            ax = _figure((6.4, 4.8)).subplots()
        xs = np.asarray(g[x].values, dtype=float) / x_scale
        ax.pcolormesh(_edges(xs), _edges(g[y].values), codes, cmap=ListedColormap([palette[c] for c in present]),
                      vmin=-0.5, vmax=len(present) - 0.5, shading="flat")
        ax.set_xlabel(x_label or x)
        ax.set_ylabel(y_label or y)
        if title:
            ax.set_title(title)
        handles = [Patch(facecolor=palette[c], edgecolor="0.3", label=c) for c in present]
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
                  title={"final_kind": "final shape"}.get(var, "sequence"))
    return ax


def pulse_phase_maps(ds, label: str, t_m: float, title: str | None = None):
    """Transition sequence and final shape side by side over (beta, pulse width / t_m) of a pulse sweep.

    label: the pulse family (e.g. 'UP(w)'), used in the panel titles. Returns the Figure.
    """
    fig = _figure((12.5, 4.8))
    axes = fig.subplots(1, 2)
    t_end = float(ds.attrs["t_end"])
    for ax, var, what in zip(axes, ("sequence", "final_kind"),
                             ("transition sequence", f"final shape (t = {t_end:g})")):
        phase_map_figure(ds, var, x="width", y="beta", x_scale=t_m, x_label="pulse width w / t_m",
                         y_label="field strength beta", title=f"{label}: {what}", ax=ax)
    if title:
        fig.suptitle(title, fontsize=9)
    return fig
