"""Figure of the report's detection-power section: the fraction of simulated records the
residual verdict rejects, per unmodeled source, with its Clopper-Pearson 95% interval."""

import numpy as np

from mcstudy.plotting.style import finish, new_figure, theme


def detection_figure(table, fig=None):
    """Rejection rate per source at its payoff limit (bars with 95% intervals), beside
    the mismatch-free false-alarm rate; sources measured at several levels are drawn as
    curves against the level over the payoff limit in a second panel.

    Parameters
    ----------
    table : pandas.DataFrame
        ``source, level, of_payoff_limit, records, rejected, rate, rate_ci_low,
        rate_ci_high`` (the ``detection`` table; source ``none`` is the control).
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    ctrl = table[table["source"] == "none"]
    at = table[(table["source"] != "none") & np.isclose(
        table["of_payoff_limit"].astype(float).fillna(np.nan), 1.0)]
    multi = table[table["source"] != "none"].groupby("source").size().max() > 1 \
        if len(table) > len(ctrl) else False
    with theme():
        fig = new_figure((13 if multi else 9, 0.35 * len(at) + 2.2), fig)
        axes = fig.subplots(1, 2 if multi else 1, squeeze=False)[0]
        ax = axes[0]
        y = np.arange(len(at))
        rate = at["rate"].to_numpy(float)
        err = [rate - at["rate_ci_low"].to_numpy(float),
               at["rate_ci_high"].to_numpy(float) - rate]
        ax.barh(y, rate, xerr=err, color="C0", capsize=3, height=0.6)
        ax.set_yticks(y, at["source"], fontsize="small")
        ax.invert_yaxis()
        if len(ctrl):
            c = ctrl.iloc[0]
            ax.axvspan(c["rate_ci_low"], c["rate_ci_high"], color="0.85", zorder=0)
            ax.axvline(c["rate"], color="k", ls=":", lw=1,
                       label=f"no mismatch: {100 * c['rate']:.0f}% rejected "
                             f"(95% interval {100 * c['rate_ci_low']:.0f}-"
                             f"{100 * c['rate_ci_high']:.0f}%)")
            ax.legend(fontsize="small", loc="lower right", frameon=True)
        n = int(at["records"].iloc[0]) if len(at) else 0
        ax.set(xlim=(0, 1.02), xlabel=f"fraction of {n} records rejected (95% interval)",
               title="each source at its payoff limit")
        if multi:
            ax2 = axes[1]
            for src, d in table[table["source"] != "none"].groupby("source", sort=False):
                ax2.plot(d["of_payoff_limit"], d["rate"], "o-", ms=3, label=src)
            ax2.set_xscale("log")
            ax2.set(ylim=(-0.02, 1.02), xlabel="level / payoff limit",
                    ylabel="fraction rejected", title="against level")
            ax2.legend(fontsize=6, frameon=False)
        fig.suptitle("Detection power of the residual verdict (records simulated with one "
                     "unmodeled source, estimated with the scenario's filter)")
        return finish(fig)
