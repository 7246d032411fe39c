"""The page of ``mcstudy estimate --report DIR``: one self-contained HTML file
(``DIR/index.html``, figures inline as PNG data URIs) with the residuals, NIS per window
against its band, the Allan deviation against the white-noise slope, and the estimates
with error bars against the prior.

Figures use matplotlib's object API (:class:`matplotlib.figure.Figure`), never pyplot or
``matplotlib.use``.
"""

import base64
import html
import io
import os
import tempfile
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from mcstudy.io.records import RecordError
from mcstudy.model.errormodel import LAYOUT

PAGE = "index.html"


#: how every page :func:`page_html` writes begins (a page beginning otherwise is not ours)
PAGE_MARKER = '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>mcstudy estimate: '


def check_report_dir(folder, force=False):
    """Refuse (RecordError) a report folder that is a file or already has a page."""
    p = Path(folder)
    if p.exists() and not p.is_dir():
        raise RecordError(f"{p}: --report must be a folder, this is a file")
    if (p / PAGE).exists() or (p / PAGE).is_symlink():
        if not force:
            raise RecordError(f"{p / PAGE}: exists; refusing to overwrite (use --force)")
        from mcstudy.config.scenario import ScenarioError
        from mcstudy.io.outdir import claim_file
        try:                            # --force replaces only a page mcstudy wrote
            claim_file(p / PAGE, PAGE_MARKER)
        except ScenarioError as e:
            raise RecordError(str(e)) from None
    probe = p
    while not probe.exists():
        probe = probe.parent
    if not os.access(probe, os.W_OK):
        raise RecordError(f"{p}: folder is not writable")


def _png(fig):
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=96, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def fig_residuals(res):
    """Whitened residuals of both accelerometers over time (N(0, 1) under the model)."""
    r = res.residuals
    fig = Figure(figsize=(8, 3.2))
    ax = fig.add_subplot()
    t = r.times_s / 3600.0
    for c, color in ((0, "tab:blue"), (1, "tab:orange")):
        ax.plot(t, r.e[:, c], ".", ms=1, color=color, alpha=0.35,
                label=f"accelerometer {c + 1}")
        k = max(1, len(t) // 200)
        w = np.convolve(r.e[:, c] ** 2, np.ones(k) / k, mode="same") ** 0.5
        ax.plot(t, w, "-", color=color, lw=1.2)
    ax.axhline(1, color="k", lw=0.6, ls="--")
    ax.set(xlabel="time, h", ylabel="whitened residual (1)",
           title=f"{r.kind}: points and running RMS (dashed: 1)")
    ax.legend(loc="upper right", fontsize=8, markerscale=8)
    return fig


def fig_nis(res):
    """Mean NIS per window with its chi-square band (Bonferroni over windows)."""
    t = next(x for x in res.tests if x.name == "nis_windows").detail
    start = np.array(t["window_start_s"]) / 3600.0
    steps = np.array(t["window_steps"], dtype=float)
    used = steps > 0
    mean = np.array(t["window_nis"])[used] / steps[used]
    band = np.array(t["window_band"])[used] / steps[used, None]
    fig = Figure(figsize=(8, 3))
    ax = fig.add_subplot()
    width = (start[1] - start[0]) if len(start) > 1 else 1.0
    x = start[used] + width / 2
    ax.fill_between(x, band[:, 0], band[:, 1], step="mid", color="0.85",
                    label="band (per-window false-alarm rate, Bonferroni)")
    ax.plot(x, mean, "o-", color="tab:blue", label="mean NIS in window")
    ax.axhline(2, color="k", lw=0.6, ls="--")
    ax.set(xlabel="window centre, h", ylabel="mean NIS (2 dof)", title="NIS over time")
    ax.legend(fontsize=8, loc="best", framealpha=0.6)
    return fig


def fig_allan(res):
    """Allan deviation of the whitened residuals with the white-noise slope."""
    d = next(x for x in res.tests if x.name == "allan").detail
    tau = np.array(d["tau_s"])
    fig = Figure(figsize=(6, 4))
    ax = fig.add_subplot()
    for c in range(2):
        ax.loglog(tau, d["adev"][c], "o-", ms=3, label=f"accelerometer {c + 1}")
    ax.loglog(tau, d["white"], "k--", lw=1, label="white noise, slope -1/2")
    ax.loglog(tau, d["limit"], "r:", lw=1, label="rejection limit")
    ax.set(xlabel="averaging time tau, s", ylabel="Allan deviation (whitened, 1)",
           title="Allan deviation of the residuals")
    ax.legend(fontsize=8)
    return fig


def fig_estimates(res, truth_si=None):
    """Estimates and 1-sigma error bars over the prior sigma; the prior is +-1."""
    sd0 = res.prior_sd_si
    x = res.estimate_si / sd0
    e = res.sd_si / sd0
    fig = Figure(figsize=(9, 3.6))
    ax = fig.add_subplot()
    i = np.arange(LAYOUT.n)
    ax.axhspan(-1, 1, color="0.9", label="prior +-1 sigma")
    ax.errorbar(i, x, yerr=e, fmt="o", ms=3, capsize=2, label="estimate +- sd")
    if truth_si is not None:
        ax.plot(i, truth_si / sd0, "x", color="tab:red", label="truth (sidecar)")
    ax.set_xticks(i, LAYOUT.labels, rotation=70, fontsize=7)
    ax.set(ylabel="value / prior sigma", title="estimates at the end of the program")
    ax.legend(fontsize=8, ncol=3)
    return fig


def page_html(res, doc):
    """The page as one HTML string."""
    esc = html.escape
    truth = res.truth_si
    figs = [("Residuals", fig_residuals(res)), ("NIS per window", fig_nis(res)),
            ("Allan deviation", fig_allan(res)),
            ("Estimates against the prior", fig_estimates(res, truth))]
    v = doc["verdict"]
    rows = "".join(
        f"<tr><td>{esc(t['name'])}</td><td class={'ok' if t['passed'] else 'bad'}>"
        f"{'pass' if t['passed'] else 'REJECT'}</td><td>{t['statistic']:.4g}</td>"
        f"<td>{esc(', '.join(f'{x:.4g}' for x in t['threshold']))}</td>"
        f"<td>{t['false_alarm_rate']:g}</td><td>{esc(t['description'])}</td></tr>"
        for t in v["tests"])
    prow = "".join(
        f"<tr><td>{esc(p['label'])}</td><td>{esc(p['unit'])}</td><td>{p['estimate']:.5g}</td>"
        f"<td>{p['sd']:.4g}</td><td>{p['prior_sd']:.4g}</td></tr>" for p in doc["parameters"])
    s = doc["record_summary"]
    nees = ""
    if doc.get("nees") is not None:
        n = doc["nees"]
        nees = (f"<p>NEES against the sidecar's true parameters: {n['value']:.2f} (23 dof, "
                f"95% band {n['band'][0]:.1f} to {n['band'][1]:.1f}).</p>")
    body = "".join(f"<h2>{esc(t)}</h2><img alt='{esc(t)}' src='{_png(f)}'>" for t, f in figs)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>mcstudy estimate: {esc(doc['record'])}</title>
<style>body{{font-family:sans-serif;max-width:980px;margin:1em auto;padding:0 1em}}
table{{border-collapse:collapse;font-size:90%}}td,th{{border:1px solid #ccc;padding:2px 6px}}
.ok{{color:#070}}.bad{{color:#b00;font-weight:bold}}img{{max-width:100%}}</style></head>
<body><h1>Record {esc(doc['record'])}</h1>
<p>Scenario <b>{esc(doc['scenario'])}</b>, estimator <b>{esc(doc['estimator'])}</b>;
{s['rows']} rows ({s['rows_per_step']} per filter step), {s['missing_rows']} missing,
{s['nan_rows']} with NaN, {s['gap_steps']} gap steps predicted through.</p>
<p><b>{esc(v['line'])}</b> (family-wise false-alarm rate at most
{v['family_false_alarm_rate']:g}, {esc(v['correction'])}; tests on the
{esc(v['residuals'])}).</p>{nees}
<table><tr><th>test</th><th>result</th><th>statistic</th><th>threshold</th>
<th>false-alarm rate</th><th>what</th></tr>{rows}</table>
{body}
<h2>Estimates (scenario-file units)</h2>
<table><tr><th>label</th><th>unit</th><th>estimate</th><th>sd</th><th>prior sd</th></tr>{prow}
</table></body></html>
"""


def write_record_page(res, folder, force=False):
    """Write ``folder/index.html`` atomically; returns its path."""
    check_report_dir(folder, force)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    text = page_html(res, res.to_dict())
    path = folder / PAGE
    fd, tmp = tempfile.mkstemp(prefix=f".{PAGE}.", dir=folder)
    try:
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
