"""Figures of the study: ``beadpress figure size-sweep|evolution|stress-sweep|outcome-map SOURCE -o OUT.png|OUT.pdf``.

* ``size-sweep RESULTS`` -- E/E0, H/H0 and phi against the cell size N for SC and BCC: mean ± sd over the
  seeds of each N as error bars (SC and BCC drawn a little apart in N, so neither hides the other), every
  run a marker by its structure verdict (RESULTS: a sweep directory or its results.parquet / results.csv);
* ``evolution RUN`` -- energy per bead, principal stresses, packing fraction, principal log strains and the
  structure fractions (``structure_timeseries.csv``, computed from ``trajectory.extxyz`` when missing)
  against time for one run directory;
* ``stress-sweep RESULTS`` -- E/E0, principal log strains and phi against dsigma = Delta sigma0 / sigma0
  (mean ± sd over seeds; the three strains drawn a little apart in dsigma and in different line styles,
  since y and z coincide on the Bain path), with the rigid-bead Bain-path strains (BCC -> FCC:
  ln(sqrt(6)/2) = +0.2027 along the reduced stress, ln(sqrt(3)/2) = -0.1438 across), and the phi(t) curves;
* ``outcome-map RESULTS [RESULTS ...]`` -- stacked outcome probabilities over seeds against N (one panel per
  lattice) and against dsigma (one panel per lattice and N), from :mod:`beadpress.study.outcomes`.

Strains are log strains ln(L/L0), the unit of the engine's files and of the report's tables.  Every figure
function returns a matplotlib Figure; :func:`save`
writes it as PNG (200 dpi) or PDF by the file suffix.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from beadpress.errors import BeadpressError
from beadpress.study.plotting import LATTICE_COLOURS, FigureError, outcome_colours, pyplot, save

BAIN_ALONG = math.sqrt(6.0) / 2.0 - 1.0   # +0.2247: cell edge along the reduced stress, rigid beads
BAIN_ACROSS = math.sqrt(3.0) / 2.0 - 1.0  # -0.1340: the two edges across it
BAIN_ALONG_LN = math.log(math.sqrt(6.0) / 2.0)   # +0.2027: the same as log strains (the tables' unit)
BAIN_ACROSS_LN = math.log(math.sqrt(3.0) / 2.0)  # -0.1438
_MARKERS = ["o", "s", "^", "D", "v", "P", "X", "*", "<", ">", "h", "p"]
_PHASE_ORDER = ["defect-free sc", "defective sc", "defect-free bcc", "defective bcc", "defect-free cI16",
                "defective cI16", "defect-free fcc", "defective fcc", "defect-free hcp", "defective hcp",
                "defect-free sh", "defective sh", "defect-free cI8", "defective cI8", "other crystal", "amorphous"]


#: notes about the figure being made (a partial sweep), printed by ``main`` after the figure is written
NOTES: list = []


#: Fill styles that tell markers of one shape apart: open, then filled, then half-filled (36 verdicts unique).
_FILLS = ("none", "full", "left")


def phase_markers(phases) -> dict:
    """A stable marker style per phase verdict (order of _PHASE_ORDER, then first appearance): (shape, fill),
    fill in :data:`_FILLS`; unique for up to len(_MARKERS) x len(_FILLS) verdicts (:func:`marker_kw`)."""
    uniq = []
    for p in list(_PHASE_ORDER) + list(phases):
        if p in set(phases) and p not in uniq:
            uniq.append(p)
    n = len(_MARKERS)
    return {p: (_MARKERS[i % n], _FILLS[(i // n) % len(_FILLS)]) for i, p in enumerate(uniq)}


def marker_kw(style, colour) -> dict:
    """matplotlib keywords of a :func:`phase_markers` style drawn in ``colour``."""
    shape, fill = style
    if fill == "none":
        return dict(marker=shape, color=colour, mfc="none")
    return dict(marker=shape, color=colour, mfc=colour, fillstyle=fill, mfcalt="none")


def _phase_label(p) -> str:
    return p if isinstance(p, str) and p else "not identified"


def _results(source):
    from beadpress.study.sweep import SweepError, read_results

    try:
        df = read_results(source)
    except SweepError as e:
        raise FigureError(str(e)) from None
    from beadpress.study.sweep import unfinished_note

    note = unfinished_note(df)
    if note:  # a partial sweep is drawn, and said to be partial (printed once the figure is written)
        NOTES.append(f"{source}: {note}")
    need = {"lattice", "phi", "E/E0", "H/H0", "status"}
    if not need <= set(df.columns):
        raise FigureError(f"{str(source)!r} lacks the columns {', '.join(sorted(need - set(df.columns)))}")
    df = df[df["status"] == "done"].copy()
    df["phase"] = [_phase_label(p) for p in df.get("phase", [""] * len(df))]
    return df


#: legend placements outside the data: below an axes, or to its right
BELOW = dict(loc="upper center", bbox_to_anchor=(0.5, -0.16), borderaxespad=0)
RIGHT = dict(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)


def _phase_legend(ax, markers, place=None):
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], ls="", label=p, **marker_kw(m, "0.3")) for p, m in markers.items()]
    if place == "figure":  # below the whole figure, in rows of 4 (the caller leaves room: _legend_rows)
        return ax.figure.legend(handles=handles, title="structure verdict", loc="outside lower center",
                                ncols=min(4, len(handles)))
    return ax.legend(handles=handles, title="structure verdict", **(place or RIGHT))


def _legend_rows(n: int, ncols: int = 4) -> int:
    return -(-n // ncols)


def _one_value(df, source, col, kind, what, other) -> None:
    """FigureError unless column ``col`` of the finished runs takes one value: ``kind`` would lump runs of
    different ``what`` together (a sweep of the wrong kind; ``other``: the figures that fit it)."""
    if col not in df:
        return
    vals = sorted({round(float(v), 12) for v in df[col].dropna()} if col != "lattice" else set(df[col].dropna()))
    if len(vals) > 1:
        shown = ", ".join(f"{v:g}" if isinstance(v, float) else str(v).upper() for v in vals[:6])
        raise FigureError(f"{kind} draws runs of one {what}, but {str(source)!r} has {len(vals)} ({shown}"
                          f"{', ...' if len(vals) > 6 else ''}): a sweep of another kind; use {other}")


# -------------------------------------------------------------------------------------------- size sweep
def _mean_sd(d, by, col):
    """(x, mean, sd, n) over the runs of each value of ``by`` (sd: sample sd, 0 for a single run)."""
    g = d.groupby(by)[col]
    m, s, n = g.mean(), g.std(ddof=1).fillna(0.0), g.count()
    return m.index.to_numpy(dtype=float), m.to_numpy(), s.to_numpy(), n.to_numpy()


def size_sweep(source):
    """E/E0, H/H0, phi against N for SC and BCC: mean ± sd over the seeds of each N (error bars; SC and BCC
    drawn a little apart in N so that neither hides the other), every run a marker by its phase verdict."""
    plt = pyplot()
    df = _results(source)
    df = df[df["lattice"].isin(["sc", "bcc"]) & df["N"].notna()]
    if df.empty:
        raise FigureError(f"{str(source)!r} has no finished sc or bcc runs with cubic cells")
    _one_value(df, source, "dsigma", "size-sweep", "Δσ0/σ0 (loading.dsigma)", "stress-sweep or outcome-map")
    _one_value(df, source, "sigma0", "size-sweep", "σ0 (loading.sigma0)", "outcome-map")
    markers = phase_markers(df["phase"].unique())
    # the verdicts' legend below the figure: its rows add height, so the panels keep theirs
    fig, axes = plt.subplots(1, 3, figsize=(13, 5.4 + 0.2 * _legend_rows(len(markers))), constrained_layout=True)
    panels = [("E/E0", r"$E/E_0$ (energy per bead / ideal crystal)"),
              ("H/H0", r"$H/H_0$ (enthalpy per bead / ideal crystal)"),
              ("phi", r"packing fraction $\varphi$")]
    seeds = df.groupby(["lattice", "N"]).size()
    nmin, nmax = int(seeds.min()), int(seeds.max())
    nlab = f"{nmin}" if nmin == nmax else f"{nmin}–{nmax}"
    for ax, (col, label) in zip(axes, panels):
        for k, lat in enumerate(("sc", "bcc")):
            d = df[df["lattice"] == lat]
            if d.empty:
                continue
            c = LATTICE_COLOURS[lat]
            dx = -0.15 if k == 0 else 0.15
            x, m, sd, _ = _mean_sd(d, "N", col)
            ax.errorbar(x + dx, m, yerr=sd, fmt="-", color=c, lw=1, elinewidth=1.2, capsize=2.5, alpha=0.85,
                        label=f"{lat.upper()}, mean ± sd")
            for ph, g in d.groupby("phase"):
                ax.plot(g["N"] + dx, g[col], ls="", ms=6, mew=1.0, alpha=0.8, **marker_kw(markers[ph], c))
            if col == "phi":
                ax.axhline(float(d["phi0"].iloc[0]), color=c, ls=":", lw=1, label=rf"$\varphi_0$ ideal {lat.upper()}")
        if col != "phi":
            ax.axhline(1.0, color="0.5", ls=":", lw=1)
        ax.set_xlabel(r"cell size $N$ (conventional cells per edge)")
        ax.set_ylabel(label)
    axes[0].legend(title=f"initial lattice ({nlab} seeds per N)", **BELOW)
    axes[2].legend(**BELOW)
    _phase_legend(axes[1], markers, "figure")
    s0 = df["sigma0"].iloc[0] if "sigma0" in df else float("nan")
    fig.suptitle(rf"Collapse of SC and BCC crystals against cell size, $\sigma_0$ = {s0:g} Pa "
                 f"(error bars: sd over {nlab} seeds; markers: single runs)")
    return fig


# -------------------------------------------------------------------------------------------- evolution
def _read_run(run):
    import pandas as pd

    rd = Path(run)
    if not rd.is_dir():
        raise FigureError(f"run directory {str(run)!r} does not exist" if not rd.exists()
                          else f"{str(run)!r} is not a run directory")
    from beadpress.engine.rundir import RunDir

    ts = RunDir(rd).timeseries_file
    if not ts.exists():
        raise FigureError(f"{str(run)!r} has no timeseries.csv (not a run directory?)")
    try:
        df = pd.read_csv(ts)
    except Exception as e:
        raise FigureError(f"{str(ts)!r} cannot be read ({' '.join(str(e).split())[:100]})") from None
    need = {"time", "sxx", "syy", "szz", "ex", "ey", "ez", "phi", "energy_per_bead"}
    if df.empty or not need <= set(df.columns):
        raise FigureError(f"{str(ts)!r} is empty or lacks the columns {', '.join(sorted(need - set(df.columns)))}")
    # a truncated or damaged file: keep the rows whose numbers are all readable and finite
    used = sorted(need | ({"syz", "sxz", "sxy"} & set(df.columns)))
    num = df[used].apply(pd.to_numeric, errors="coerce")
    keep = np.isfinite(num.to_numpy(dtype=float)).all(axis=1)
    df = df.assign(**{c: num[c] for c in used})[keep].reset_index(drop=True)
    try:
        with open(ts, "rb") as fh:
            fh.seek(max(ts.stat().st_size - 1, 0))
            cut = fh.read(1) not in (b"\n", b"")
    except OSError:
        cut = False
    if cut:  # the last row was cut mid-line: its last number may have lost digits
        df = df.iloc[:-1]
    if df.empty:
        raise FigureError(f"{str(ts)!r} has no complete row of finite numbers (truncated or corrupt)")
    try:
        summary = RunDir(rd).summary()
    except BeadpressError:  # a corrupt summary.json: the time series alone
        summary = None
    return df, summary.to_dict() if summary is not None else {}


def principal_stresses(df) -> np.ndarray:
    """(rows, 3) eigenvalues of the stress tensor of each timeseries row, ascending (most compressive first)."""
    cols = ["sxx", "syy", "szz", "syz", "sxz", "sxy"]
    v = np.stack([df[c].to_numpy() if c in df else np.zeros(len(df)) for c in cols], -1)
    t = np.zeros((len(df), 3, 3))
    t[:, 0, 0], t[:, 1, 1], t[:, 2, 2] = v[:, 0], v[:, 1], v[:, 2]
    t[:, 1, 2] = t[:, 2, 1] = v[:, 3]
    t[:, 0, 2] = t[:, 2, 0] = v[:, 4]
    t[:, 0, 1] = t[:, 1, 0] = v[:, 5]
    return np.linalg.eigvalsh(t)


def structure_panel(ax, df, t_end=None):
    """Stacked class fractions of a structure time series (:mod:`beadpress.study.structure_timeseries`)
    against time on ``ax``; returns the classes drawn."""
    from beadpress.study.plotting import CLASS_NAMES, class_colour

    cols = [c for c in df.columns if c.startswith("frac_")]
    names = [c[5:] for c in cols if df[c].max() > 0]
    t = df["time"].to_numpy(dtype=float)
    ys = [df[f"frac_{c}"].to_numpy(dtype=float) for c in names]
    colours = [class_colour(c) for c in names]
    ax.stackplot(t, ys, colors=colours, labels=[CLASS_NAMES.get(c, c) for c in names], step="post" if len(t) < 3
                 else None, alpha=0.9)
    ax.plot(t, np.zeros_like(t), "|", color="k", ms=6)  # frame times
    ax.set_ylim(0, 1)
    ax.set_ylabel("structure fractions\n(per-bead classes)")
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), borderaxespad=0, title="class")
    return names


def evolution(run):
    """Energy, principal stresses, phi, principal strains and the structure fractions against time."""
    plt = pyplot()
    df, s = _read_run(run)
    from beadpress.study import structure_timeseries as sts

    try:
        st = sts.load(run)
    except sts.StructureSeriesError:
        st = None
    t = df["time"].to_numpy()
    fig, axes = plt.subplots(5, 1, figsize=(7.5, 11), sharex=True, constrained_layout=True)
    axes[0].plot(t, df["energy_per_bead"], color="k")
    axes[0].set_ylabel("elastic energy\nper bead $E$ [J]")
    ps = principal_stresses(df)
    for i, (c, ls) in enumerate(zip(["tab:blue", "tab:orange", "tab:green"], ["-", "--", ":"])):
        axes[1].plot(t, -ps[:, i] / 1e6, color=c, ls=ls, label=rf"$-\sigma_{i + 1}$")
    axes[1].set_ylabel("principal stresses\n(compression) [MPa]")
    axes[1].legend(**RIGHT)
    axes[2].plot(t, df["phi"], color="k")
    axes[2].set_ylabel(r"packing fraction $\varphi$")
    for ax_name, c, ls in zip(["ex", "ey", "ez"], ["tab:blue", "tab:orange", "tab:green"], ["-", "--", ":"]):
        axes[3].plot(t, df[ax_name], color=c, ls=ls, label=rf"$\ln(L_{ax_name[1]}/L_{{{ax_name[1]}0}})$")
    axes[3].set_ylabel("principal log strains")
    axes[3].legend(**RIGHT)
    if st is not None and len(st):
        structure_panel(axes[4], st)
    else:
        axes[4].text(0.5, 0.5, "no trajectory frames (run with output.frame_every > 0)", ha="center",
                     va="center", transform=axes[4].transAxes)
        axes[4].set_ylabel("structure fractions")
    axes[4].set_xlabel("time $t$ [s]")
    title = Path(run).resolve().name
    if s:
        cells = "x".join(str(c) for c in s.get("cells", []))
        title = (f"{s.get('lattice', '?').upper()} {cells}, dsigma = {s.get('dsigma', 0):g}: "
                 f"{s.get('phase', '') or 'not identified'}, {s.get('steps', '?')} steps")
    fig.suptitle(title)
    return fig


# -------------------------------------------------------------------------------------------- stress sweep
def _sweep_dir(source) -> Path:
    p = Path(source)
    return p if p.is_dir() else p.parent


def stress_sweep(source):
    """E/E0, principal log strains and phi against dsigma (mean ± sd over the seeds of each dsigma, every run
    a marker by its verdict), the rigid-bead Bain-path strains, and the phi(t) curves of the runs."""
    plt = pyplot()
    import pandas as pd

    from beadpress.engine.rundir import RunDir
    from beadpress.study.sweep import run_dir

    df = _results(source)
    if "dsigma" not in df or df["dsigma"].nunique() < 1 or df.empty:
        raise FigureError(f"{str(source)!r} has no finished runs with a dsigma column")
    _one_value(df, source, "lattice", "stress-sweep", "initial lattice", "outcome-map or size-sweep")
    _one_value(df, source, "N", "stress-sweep", "cell size N", "outcome-map or size-sweep")
    _one_value(df, source, "sigma0", "stress-sweep", "σ0 (loading.sigma0)", "outcome-map")
    df = df.sort_values("dsigma")
    markers = phase_markers(df["phase"].unique())
    ds_all = np.unique(df["dsigma"].to_numpy(dtype=float))
    step = float(np.diff(ds_all).min()) if len(ds_all) > 1 else 0.1
    seeds = df.groupby("dsigma").size()
    nlab = f"{int(seeds.min())}" if seeds.min() == seeds.max() else f"{int(seeds.min())}–{int(seeds.max())}"
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)

    def mean_sd(ax, col, colour, dx=0.0, ls="-", label=None):
        x, m, sd, _ = _mean_sd(df, "dsigma", col)
        ax.errorbar(x + dx, m, yerr=sd, fmt=ls, color=colour, lw=1, elinewidth=1.2, capsize=2.5, alpha=0.85,
                    label=label)
        for ph, g in df.groupby("phase"):
            ax.plot(g["dsigma"] + dx, g[col].astype(float), ls="", ms=6, alpha=0.8,
                    **marker_kw(markers[ph], colour))

    ax = axes[0, 0]
    mean_sd(ax, "E/E0", "k", label=f"mean ± sd ({nlab} seeds)")
    ax.axhline(1.0, color="0.5", ls=":", lw=1)
    ax.set_ylabel(r"$E/E_0$ (energy per bead / ideal crystal)")
    _phase_legend(ax, markers)
    ax = axes[0, 1]
    comps = [("ex", "tab:blue", "-", r"$\ln(L_x/L_{x0})$ (along the reduced stress)"),
             ("ey", "tab:orange", "--", r"$\ln(L_y/L_{y0})$"), ("ez", "tab:green", ":", r"$\ln(L_z/L_{z0})$")]
    for k, (col, c, ls, lab) in enumerate(comps):
        mean_sd(ax, col, c, dx=(k - 1) * 0.12 * step, ls=ls, label=lab)  # apart in x: y and z coincide on Bain
    ax.axhline(BAIN_ALONG_LN, color="tab:blue", ls="--", lw=0.8,
               label=rf"Bain path along: $\ln(\sqrt{{6}}/2)$ = {BAIN_ALONG_LN:+.4f}")
    ax.axhline(BAIN_ACROSS_LN, color="tab:orange", ls="--", lw=0.8,
               label=rf"Bain path across: $\ln(\sqrt{{3}}/2)$ = {BAIN_ACROSS_LN:+.4f}")
    ax.set_ylabel(r"principal log strains $\ln(L/L_0)$ (mean ± sd)")
    ax.legend(**RIGHT)
    ax = axes[1, 0]
    mean_sd(ax, "phi", "k", label=f"mean ± sd ({nlab} seeds)")
    ph0 = df.groupby("dsigma")["phi0"].first()
    ax.plot(ph0.index, ph0.values, ":", color="tab:red", label=r"$\varphi_0$ ideal initial crystal")
    ax.set_ylabel(r"packing fraction $\varphi$")
    ax.legend(**RIGHT)
    for a in (axes[0, 0], axes[0, 1], axes[1, 0]):
        a.set_xlabel(r"$\Delta\sigma_0/\sigma_0$ (reduction of the $x$ compression)")
    ax = axes[1, 1]
    root = _sweep_dir(source)
    import matplotlib as mpl

    ds = df["dsigma"].to_numpy(dtype=float)
    norm = mpl.colors.Normalize(vmin=ds.min(), vmax=ds.max() if ds.max() > ds.min() else ds.min() + 1)
    cmap = mpl.colormaps["viridis"]
    drawn = 0
    for _, row in df.iterrows():
        ts = RunDir(run_dir(root, row["name"])).timeseries_file
        if not ts.exists():
            continue
        try:  # a truncated or damaged run timeseries: draw its readable rows, skip it if none
            d = pd.read_csv(ts, usecols=["time", "phi"]).apply(pd.to_numeric, errors="coerce").dropna()
        except (OSError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
            continue
        if d.empty:
            continue
        ax.plot(d["time"], d["phi"], color=cmap(norm(row["dsigma"])), lw=0.8, alpha=0.8)
        drawn += 1
    if drawn:
        sm = mpl.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(sm, ax=ax, label=r"$\Delta\sigma_0/\sigma_0$")
    else:
        ax.text(0.5, 0.5, "no run timeseries found next to the results", ha="center", transform=ax.transAxes)
    ax.set_xlabel("time $t$ [s]")
    ax.set_ylabel(rf"packing fraction $\varphi(t)$ ({drawn} runs)")
    lat = ", ".join(sorted({f"{r.lattice.upper()} {int(r.N)}^3" if r.N == r.N else r.lattice for r in df.itertuples()}))
    fig.suptitle(f"Deviatoric sweep of {lat} (error bars: sd over {nlab} seeds; markers: single runs)")
    return fig


# -------------------------------------------------------------------------------------------- outcome map
def _outcome_order(groups) -> list:
    seen = []
    order = {p.lower(): i for i, p in enumerate(_PHASE_ORDER)}
    for g in groups:
        for o in g.outcomes:
            if o.outcome not in seen:
                seen.append(o.outcome)
    return sorted(seen, key=lambda o: (order.get(o.split(" (")[0].split(" / ")[0].lower(), len(order)), o))


def outcome_map(source):
    """Stacked outcome probabilities (over the seeds of each point; the Wilson 95 % interval of the bottom
    segment's outcome as an error bar at its top; the run count above each bar): against N, one panel per lattice
    (and per other
    group value), and against Δσ0/σ0, one panel per lattice and N where Δσ0/σ0 varies."""
    plt = pyplot()
    from beadpress.study import outcomes as bo

    try:
        df = bo.read(source if isinstance(source, (list, tuple)) else [source])
    except bo.OutcomesError as e:
        raise FigureError(str(e)) from None
    groups = bo.table(df)
    groups = [g for g in groups if g.n > 0]
    if not groups:
        raise FigureError(f"{str(source)!r} has no finished runs")
    keys = list(groups[0].key)
    panels = []  # (title, x column, [groups])
    for xcol in ("N", "dsigma"):
        if xcol not in keys:
            continue
        rest = [k for k in keys if k != xcol]
        by_rest: dict = {}
        for g in groups:
            by_rest.setdefault(tuple(g.key[k] for k in rest), []).append(g)
        for rk, gs in by_rest.items():
            if len({g.key[xcol] for g in gs}) >= 2:
                lab = ", ".join(_key_label(k, v) for k, v in zip(rest, rk) if k != "sigma0")
                panels.append((lab, xcol, sorted(gs, key=lambda g: float(g.key[xcol]))))
    if not panels:  # no axis varies: one bar per group, named by its whole key (N alone may repeat)
        xcol = "N" if "N" in keys and len({g.key["N"] for g in groups}) == len(groups) else None
        panels = [("", xcol, groups)]
    if len(panels) > 12:
        raise FigureError(f"{len(panels)} panels (too many group combinations); use a results table with fewer "
                          "protocol values")
    import matplotlib.patheffects as pe

    order = _outcome_order(groups)
    colours = outcome_colours(order)
    hatches, seen = {}, set()
    for o in order:  # a hatch where a colour repeats in this figure (two labels that name no structure)
        key = tuple(round(c, 3) for c in colours[o])
        hatches[o] = "//" if "not converged" in o else ("xx" if key in seen else None)
        seen.add(key)
    ncol = min(2, len(panels))
    nrow = (len(panels) + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(6.4 * ncol + 2.5, 3.6 * nrow), squeeze=False,
                             constrained_layout=True)
    for ax, (title, xcol, gs) in zip(axes.flat, panels):
        x = np.arange(len(gs))
        bottom = np.zeros(len(gs))
        for o in order:
            p = np.array([next((q.p for q in g.outcomes if q.outcome == o), 0.0) for g in gs])
            if not p.any():
                continue
            ax.bar(x, p, bottom=bottom, color=colours[o], edgecolor="k", linewidth=0.4, width=0.8,
                   hatch=hatches[o])
            bottom += p
        for i, g in enumerate(gs):  # Wilson interval of the bottom segment's outcome, at its top
            first = min(g.outcomes, key=lambda q: order.index(q.outcome))
            eb = ax.errorbar(i, first.p, yerr=[[first.p - first.ci[0]], [first.ci[1] - first.p]], fmt="none",
                             ecolor="k", elinewidth=0.9, capsize=2.5)
            for art in eb.lines[1] + eb.lines[2]:  # a white outline: visible on dark segments too
                art.set_path_effects([pe.Stroke(linewidth=2.6, foreground="w"), pe.Normal()])
            ax.text(i, 1.02, f"{g.n}", ha="center", va="bottom", fontsize=7)
        ax.set_xticks(x)
        ax.set_xticklabels([_key_label(xcol, g.key[xcol], short=True) if xcol else
                            ", ".join(_key_label(k, v) for k, v in g.key.items() if k != "sigma0") for g in gs],
                           rotation=0 if len(gs) < 16 else 90)
        ax.set_ylim(0, 1.1)
        ax.set_yticks([0, 0.25, 0.5, 0.75, 1.0])
        ax.set_ylabel("probability")
        ax.set_xlabel({"N": r"cell size $N$", "dsigma": r"$\Delta\sigma_0/\sigma_0$"}.get(xcol, xcol or ""))
        ax.set_title(title, fontsize=9)
        ax.grid(False)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=colours[o], edgecolor="k", hatch=hatches[o], label=o) for o in order]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(4, len(handles)),
               title="outcome (structure verdict)")
    fig.suptitle("Outcome probabilities over seeds\n(number above a bar: finished runs; error bar: Wilson 95 % "
                 "interval of the bottom segment's outcome)", fontsize=10)
    return fig


def _key_label(k, v, short=False) -> str:
    from beadpress.study.outcomes import _fmt_key

    if k == "lattice":
        return str(v).upper()
    if short:
        return _fmt_key(v)
    name = {"N": "N", "dsigma": "Δσ0/σ0", "sigma0": "σ0"}.get(k, k)
    return f"{name} = {_fmt_key(v)}"


KINDS = {"size-sweep": size_sweep, "evolution": evolution, "stress-sweep": stress_sweep, "outcome-map": outcome_map}


def main(argv=None) -> int:
    from beadpress.subcommand import OneLineParser, parse

    argv = list(sys.argv[1:] if argv is None else argv)
    p = OneLineParser(prog="beadpress figure", description="Figures of a sweep (results) or of one run.")
    p.add_argument("kind", choices=list(KINDS), help="size-sweep RESULTS | evolution RUN | stress-sweep RESULTS | "
                                                     "outcome-map RESULTS [RESULTS ...]")
    p.add_argument("source", nargs="+", help="sweep directory or results file (size-sweep, stress-sweep, "
                                             "outcome-map: several are pooled); run directory (evolution)")
    p.add_argument("-o", "--out", action="append", help="output file, .png or .pdf (repeat for both; "
                                                       "default KIND.png)")
    args, rc = parse(p, argv)
    if args is None:
        return rc
    outs = args.out or [f"{args.kind}.png"]
    try:
        for o in outs:
            if Path(o).suffix.lower() not in (".png", ".pdf"):
                raise FigureError(f"-o {o!r}: the file must end in .png or .pdf")
        if len(args.source) > 1 and args.kind != "outcome-map":
            raise FigureError(f"{args.kind} takes one source, not {len(args.source)}")
        src = args.source if args.kind == "outcome-map" else args.source[0]
        fig = KINDS[args.kind](src)
        for o in outs:
            save(fig, o)
            print(f"wrote {o}", file=sys.stderr)
        for note in dict.fromkeys(NOTES):
            print(f"beadpress figure: note: {note}", file=sys.stderr)
    except FigureError as e:
        print(f"beadpress figure: error: {e}", file=sys.stderr)
        return 2
    finally:
        NOTES.clear()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
