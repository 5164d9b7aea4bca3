"""Figures of the study: ``beadpress figure size-sweep|evolution|stress-sweep SOURCE -o OUT.png|OUT.pdf``.

* ``size-sweep RESULTS`` -- E/E0, H/H0 and phi against the cell size N for SC and BCC, markers by the
  structure verdict of each run (RESULTS: a sweep directory or its results.parquet / results.csv);
* ``evolution RUN`` -- energy per bead, principal stresses, packing fraction and principal strains against
  time for one run directory (its timeseries.csv and summary.json);
* ``stress-sweep RESULTS`` -- E/E0, principal strains and phi against dsigma = Delta sigma0 / sigma0, with
  the rigid-bead Bain-path strains (BCC -> FCC: +sqrt(6)/2 - 1 along the reduced stress, sqrt(3)/2 - 1
  across) for comparison, and the phi(t) curves of the runs (read from the sweep's run directories).

Strains are drawn as engineering strains L/L0 - 1 (the engine stores log strains ln(L/L0)), so that the
Bain-path values are the textbook ones.  Every figure function returns a matplotlib Figure; :func:`save`
writes it as PNG (200 dpi) or PDF by the file suffix.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from beadpress.errors import BeadpressError

BAIN_ALONG = math.sqrt(6.0) / 2.0 - 1.0   # +0.2247: cell edge along the reduced stress, rigid beads
BAIN_ACROSS = math.sqrt(3.0) / 2.0 - 1.0  # -0.1340: the two edges across it
LATTICE_COLOURS = {"sc": "tab:blue", "bcc": "tab:red", "fcc": "tab:green", "hcp": "tab:purple", "sh": "tab:brown",
                   "ci16": "tab:orange"}
_MARKERS = ["o", "s", "^", "D", "v", "P", "X", "*", "<", ">", "h", "p"]
_PHASE_ORDER = ["defect-free sc", "defective sc", "defect-free bcc", "defective bcc", "defect-free cI16",
                "defective cI16", "defect-free fcc", "defective fcc", "defect-free hcp", "defective hcp",
                "defect-free sh", "defective sh", "other crystal", "amorphous"]


class FigureError(BeadpressError, ValueError):
    """Unusable input for a figure (one-line message)."""


def _plt():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 10, "axes.grid": True, "grid.alpha": 0.3, "legend.fontsize": 8})
    return plt


def save(fig, out) -> Path:
    out = Path(out)
    if out.suffix.lower() not in (".png", ".pdf"):
        raise FigureError(f"-o {str(out)!r}: the file must end in .png or .pdf")
    out.parent.mkdir(parents=True, exist_ok=True)
    from beadpress import files

    with files.atomic_path(out, keep_suffix=True) as tmp:
        fig.savefig(tmp, dpi=200, bbox_inches="tight")
    return out


def phase_markers(phases) -> dict:
    """A stable marker per phase verdict (order of _PHASE_ORDER, then first appearance)."""
    uniq = []
    for p in list(_PHASE_ORDER) + list(phases):
        if p in set(phases) and p not in uniq:
            uniq.append(p)
    return {p: _MARKERS[i % len(_MARKERS)] for i, p in enumerate(uniq)}


def _phase_label(p) -> str:
    return p if isinstance(p, str) and p else "not identified"


def _results(source):
    from beadpress.study.sweep import SweepError, read_results

    try:
        df = read_results(source)
    except SweepError as e:
        raise FigureError(str(e)) from None
    need = {"lattice", "phi", "E/E0", "H/H0", "status"}
    if not need <= set(df.columns):
        raise FigureError(f"{str(source)!r} lacks the columns {', '.join(sorted(need - set(df.columns)))}")
    df = df[df["status"] == "done"].copy()
    df["phase"] = [_phase_label(p) for p in df.get("phase", [""] * len(df))]
    return df


def _phase_legend(ax, markers, loc="best"):
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], ls="", marker=m, color="0.3", mfc="none", label=p) for p, m in markers.items()]
    return ax.legend(handles=handles, title="structure verdict", loc=loc)


# -------------------------------------------------------------------------------------------- size sweep
def size_sweep(source):
    """E/E0, H/H0, phi against N for SC and BCC; markers by phase verdict; seeds shown as separate points,
    lines through the mean over seeds."""
    plt = _plt()
    df = _results(source)
    df = df[df["lattice"].isin(["sc", "bcc"]) & df["N"].notna()]
    if df.empty:
        raise FigureError(f"{str(source)!r} has no finished sc or bcc runs with cubic cells")
    markers = phase_markers(df["phase"].unique())
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), constrained_layout=True)
    panels = [("E/E0", r"$E/E_0$ (energy per bead / ideal crystal)"),
              ("H/H0", r"$H/H_0$ (enthalpy per bead / ideal crystal)"),
              ("phi", r"packing fraction $\varphi$")]
    for ax, (col, label) in zip(axes, panels):
        for lat in ("sc", "bcc"):
            d = df[df["lattice"] == lat]
            if d.empty:
                continue
            c = LATTICE_COLOURS[lat]
            mean = d.groupby("N")[col].mean()
            ax.plot(mean.index, mean.values, "-", color=c, lw=1, alpha=0.7, label=lat.upper())
            for ph, g in d.groupby("phase"):
                ax.plot(g["N"], g[col], ls="", marker=markers[ph], color=c, mfc="none", ms=7, mew=1.4)
            if col == "phi":
                ax.axhline(float(d["phi0"].iloc[0]), color=c, ls=":", lw=1, label=rf"$\varphi_0$ ideal {lat.upper()}")
        if col != "phi":
            ax.axhline(1.0, color="0.5", ls=":", lw=1)
        ax.set_xlabel(r"cell size $N$ (conventional cells per edge)")
        ax.set_ylabel(label)
    axes[0].legend(title="initial lattice", loc="best")
    axes[2].legend(loc="best")
    _phase_legend(axes[1], markers)
    s0 = df["sigma0"].iloc[0] if "sigma0" in df else float("nan")
    fig.suptitle(rf"Collapse of SC and BCC crystals against cell size, $\sigma_0$ = {s0:g} Pa")
    return fig


# -------------------------------------------------------------------------------------------- evolution
def _read_run(run):
    import pandas as pd

    rd = Path(run)
    if not rd.is_dir():
        raise FigureError(f"run directory {str(run)!r} does not exist" if not rd.exists()
                          else f"{str(run)!r} is not a run directory")
    ts = rd / "timeseries.csv"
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
    summary = {}
    if (rd / "summary.json").exists():
        try:
            summary = json.loads((rd / "summary.json").read_text())
        except ValueError:
            summary = {}
    return df, summary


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


def evolution(run):
    """Energy, principal stresses, phi and principal strains against time for one run."""
    plt = _plt()
    df, s = _read_run(run)
    t = df["time"].to_numpy()
    fig, axes = plt.subplots(4, 1, figsize=(7, 9), sharex=True, constrained_layout=True)
    axes[0].plot(t, df["energy_per_bead"], color="k")
    axes[0].set_ylabel("elastic energy\nper bead $E$ [J]")
    ps = principal_stresses(df)
    for i, c in enumerate(["tab:blue", "tab:orange", "tab:green"]):
        axes[1].plot(t, -ps[:, i] / 1e6, color=c, label=rf"$-\sigma_{i + 1}$")
    axes[1].set_ylabel("principal stresses\n(compression) [MPa]")
    axes[1].legend(loc="best")
    axes[2].plot(t, df["phi"], color="k")
    axes[2].set_ylabel(r"packing fraction $\varphi$")
    for ax_name, c in zip(["ex", "ey", "ez"], ["tab:blue", "tab:orange", "tab:green"]):
        a = ax_name[1]
        axes[3].plot(t, np.expm1(df[ax_name]), color=c, label=rf"$\varepsilon_{a}$ = $L_{a}/L_{{{a}0}} - 1$")
    axes[3].set_ylabel("principal strains")
    axes[3].set_xlabel("time $t$ [s]")
    axes[3].legend(loc="best")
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
    """E/E0, principal strains and phi against dsigma, Bain-path strains, and the phi(t) curves."""
    plt = _plt()
    import pandas as pd

    df = _results(source)
    if "dsigma" not in df or df["dsigma"].nunique() < 1 or df.empty:
        raise FigureError(f"{str(source)!r} has no finished runs with a dsigma column")
    df = df.sort_values("dsigma")
    markers = phase_markers(df["phase"].unique())
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    ax = axes[0, 0]
    ax.plot(df.groupby("dsigma")["E/E0"].mean(), "-", color="0.5", lw=1)
    for ph, g in df.groupby("phase"):
        ax.plot(g["dsigma"], g["E/E0"], ls="", marker=markers[ph], color="k", mfc="none", ms=7)
    ax.axhline(1.0, color="0.5", ls=":", lw=1)
    ax.set_ylabel(r"$E/E_0$ (energy per bead / ideal crystal)")
    _phase_legend(ax, markers)
    ax = axes[0, 1]
    for col, c, lab in [("ex", "tab:blue", r"$\varepsilon_x$ (along the reduced stress)"),
                        ("ey", "tab:orange", r"$\varepsilon_y$"), ("ez", "tab:green", r"$\varepsilon_z$")]:
        e = np.expm1(df[col].astype(float))
        ax.plot(df["dsigma"], e, "-", color=c, lw=1, alpha=0.6)
        for ph, g in df.groupby("phase"):
            ax.plot(g["dsigma"], np.expm1(g[col].astype(float)), ls="", marker=markers[ph], color=c, mfc="none")
        ax.plot([], [], color=c, label=lab)
    ax.axhline(BAIN_ALONG, color="tab:blue", ls="--", lw=1,
               label=rf"Bain path along: $\sqrt{{6}}/2-1$ = {BAIN_ALONG:+.4f}")
    ax.axhline(BAIN_ACROSS, color="tab:orange", ls="--", lw=1,
               label=rf"Bain path across: $\sqrt{{3}}/2-1$ = {BAIN_ACROSS:+.4f}")
    ax.set_ylabel(r"principal strains $L/L_0 - 1$")
    ax.legend(loc="best")
    ax = axes[1, 0]
    ax.plot(df.groupby("dsigma")["phi"].mean(), "-", color="0.5", lw=1)
    for ph, g in df.groupby("phase"):
        ax.plot(g["dsigma"], g["phi"], ls="", marker=markers[ph], color="k", mfc="none", ms=7)
    ax.plot(df["dsigma"], df["phi0"], ":", color="tab:red", label=r"$\varphi_0$ ideal initial crystal")
    ax.set_ylabel(r"packing fraction $\varphi$")
    ax.legend(loc="best")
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
        ts = root / "runs" / str(row["name"]) / "timeseries.csv"
        if not ts.exists():
            continue
        try:  # a truncated or damaged run timeseries: draw its readable rows, skip it if none
            d = pd.read_csv(ts, usecols=["time", "phi"]).apply(pd.to_numeric, errors="coerce").dropna()
        except (OSError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
            continue
        if d.empty:
            continue
        ax.plot(d["time"], d["phi"], color=cmap(norm(row["dsigma"])), lw=1)
        drawn += 1
    if drawn:
        sm = mpl.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(sm, ax=ax, label=r"$\Delta\sigma_0/\sigma_0$")
    else:
        ax.text(0.5, 0.5, "no run timeseries found next to the results", ha="center", transform=ax.transAxes)
    ax.set_xlabel("time $t$ [s]")
    ax.set_ylabel(r"packing fraction $\varphi(t)$")
    lat = ", ".join(sorted({f"{r.lattice.upper()} {int(r.N)}^3" if r.N == r.N else r.lattice for r in df.itertuples()}))
    fig.suptitle(f"Deviatoric sweep of {lat}")
    return fig


KINDS = {"size-sweep": size_sweep, "evolution": evolution, "stress-sweep": stress_sweep}


def main(argv=None) -> int:
    from beadpress.cli import OneLineParser, parse

    argv = list(sys.argv[1:] if argv is None else argv)
    p = OneLineParser(prog="beadpress figure", description="Figures of a sweep (results) or of one run.")
    p.add_argument("kind", choices=list(KINDS), help="size-sweep RESULTS | evolution RUN | stress-sweep RESULTS")
    p.add_argument("source", help="sweep directory or results file (size-sweep, stress-sweep); "
                                  "run directory (evolution)")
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
        fig = KINDS[args.kind](args.source)
        for o in outs:
            save(fig, o)
            print(f"wrote {o}", file=sys.stderr)
    except FigureError as e:
        print(f"beadpress figure: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
