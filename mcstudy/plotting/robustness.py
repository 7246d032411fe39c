"""Figures of the robustness section: calibrated flight RMS against the level of each
unmodeled source (ignore / consider / estimate), and the optimism of the ignoring filter's
sigmas per parameter at a stated level."""

import numpy as np

from mcstudy.plotting.style import finish, new_figure, theme

ROLE_STYLE = {"ignore": ("C3", "-"), "consider": ("C0", "--"), "estimate": ("C2", ":")}


def payoff_curves_figure(curves, rms0_km, factor, fig=None):
    """Calibrated flight RMS against level, one panel per source.

    Parameters
    ----------
    curves : pandas.DataFrame
        ``source, unit, filter, level, flight_rms_km`` (the ``payoff_curves`` table).
    rms0_km : float
        The mismatch-free calibrated flight RMS, km.
    factor : float
        The payoff factor (a horizontal line at ``factor * rms0_km``).
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    sources = list(dict.fromkeys(curves["source"]))
    ncol = 3
    nrow = max(1, int(np.ceil(len(sources) / ncol)))
    with theme():
        fig = new_figure((13, 3.2 * nrow), fig)
        axes = fig.subplots(nrow, ncol, squeeze=False)
        for ax, src in zip(axes.flat, sources):
            d = curves[curves["source"] == src]
            for role, (color, ls) in ROLE_STYLE.items():
                r = d[d["filter"] == role]
                ax.plot(r["level"], r["flight_rms_km"], color=color, ls=ls, lw=2, label=role)
            ax.axhline(factor * rms0_km, color="k", lw=0.8, ls="-.")
            ax.set_title(src, fontsize="small")
            ax.set_xlabel(f"level [{d['unit'].iloc[0]}]", fontsize="small")
            ax.set_ylabel("flight RMS [km]", fontsize="small")
        for ax in list(axes.flat)[len(sources):]:
            ax.set_visible(False)
        axes.flat[0].legend(fontsize="small", frameon=False)
        fig.suptitle(f"Calibrated flight RMS at the end against the level of each unmodeled "
                     f"source (dash-dot: {factor:g} x the mismatch-free {rms0_km:.3g} km)")
        return finish(fig)


def optimism_figure(optimism, fig=None):
    """Optimism (true sd / claimed sd) per parameter for each source at its stated level
    (a heat map, log colour scale).

    Parameters
    ----------
    optimism : pandas.DataFrame
        ``source, level, label, optimism`` (the ``optimism`` table).
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.colors import LogNorm
    table = optimism.pivot(index="source", columns="label", values="optimism")
    labels = list(dict.fromkeys(optimism["label"]))
    table = table[labels].loc[list(dict.fromkeys(optimism["source"]))]
    with theme(style="white"):
        fig = new_figure((13, 0.5 * len(table) + 2.5), fig)
        ax = fig.subplots()
        vals = np.maximum(table.to_numpy(dtype=float), 1.0)
        im = ax.imshow(vals, aspect="auto", cmap="magma_r",
                       norm=LogNorm(vmin=1.0, vmax=max(2.0, float(np.nanmax(vals)))))
        ax.set_xticks(range(len(labels)), labels, rotation=90, fontsize="small")
        ax.set_yticks(range(len(table)), table.index, fontsize="small")
        fig.colorbar(im, ax=ax, label="true sd / claimed sd")
        ax.set_title("Optimism of the ignoring filter's sigmas at each source's payoff limit")
        return finish(fig)
