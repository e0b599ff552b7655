"""The dashboard page: one self-contained HTML document (inline CSS, a few lines of inline
JavaScript, no CDN: it must work on a depot network without internet). Rendered on the
server from ``services.gate.service``'s rows; every value is escaped. The script only
refreshes the fleet table from ``/fleet`` and the plot every ``REFRESH_S`` seconds."""

from __future__ import annotations

import base64
from collections.abc import Iterable
from datetime import datetime
from html import escape

from services.fleet.monitor import VersionTally
from services.gate.rates import MEANINGFUL_KM, per_100km
from services.gate.service import BusView, VersionRow
from services.registry.records import PromotionEntry

REFRESH_S = 5
PLOT_URL = "/dashboard/disengagements.png"

_CSS = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 24px; color: #222; background: #fafafa; }
h1 { font-size: 22px; margin: 0 0 4px; } h2 { font-size: 17px; margin: 24px 0 8px; }
table { border-collapse: collapse; background: #fff; width: 100%; }
th, td { border: 1px solid #ddd; padding: 4px 8px; text-align: left; vertical-align: top; }
th { background: #f0f0f0; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
.ok { color: #1a7f37; } .bad { color: #c62828; } .muted { color: #777; }
.tag { display: inline-block; padding: 0 6px; border-radius: 8px; background: #e3ecfa; }
.checks { margin: 0; padding-left: 16px; font-size: 12px; }
.grid { display: grid; grid-template-columns: 1fr 1fr; gap: 16px; }
img { max-width: 100%; border: 1px solid #ddd; background: #fff; }
"""

_JS = """
const fmt = (v, d) => v === null || v === undefined ? "–" : (d ? Number(v).toFixed(d) : v);
async function refreshFleet() {
  try {
    const r = await fetch("/fleet");
    if (!r.ok) return;
    const rows = (await r.json()).map(b => {
      const on = b.online === null ? "<span class=muted>?</span>"
        : (b.online ? "<span class=ok>online</span>" : "<span class=muted>offline</span>");
      const cells = [b.id, b.running_version || "–", fmt(b.km, 2), fmt(b.takeovers),
                     fmt(b.spool_depth), fmt(b.updates)].map(v => {
                       const t = document.createElement("td"); t.textContent = v;
                       if (v === "stale") t.className = "bad"; return t.outerHTML; });
      return "<tr id='bus-" + b.id + "'><td>" + on + "</td>" + cells.join("") + "</tr>";
    });
    document.querySelector("#fleet tbody").innerHTML = rows.join("");
    document.querySelector("#plot").src = "%(plot)s?t=" + Date.now();
  } catch (e) { /* the next tick tries again */ }
}
setInterval(refreshFleet, %(ms)d);
"""


def _fmt(v: float | None, digits: int = 3) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _when(t: datetime | None) -> str:
    return "–" if t is None else t.strftime("%Y-%m-%d %H:%M:%S")


def _rows(rows: Iterable[str], cols: int, empty: str) -> str:
    body = "".join(rows)
    return body or f"<tr><td colspan={cols} class=muted>{escape(empty)}</td></tr>"


def _fleet(buses: list[BusView]) -> str:
    def row(b: BusView) -> str:
        if b.online is None:
            on = "<span class=muted>?</span>"
        else:
            on = "<span class=ok>online</span>" if b.online else "<span class=muted>offline</span>"
        cells = [b.id, b.running_version or "–", _fmt(b.km, 2), b.takeovers, b.spool_depth]
        tds = "".join(f"<td>{escape('–' if c is None else str(c))}</td>" for c in cells)
        updates = escape(b.updates or "–")
        klass = " class=bad" if b.updates == "stale" else ""
        return f"<tr id='bus-{escape(b.id)}'><td>{on}</td>{tds}<td{klass}>{updates}</td></tr>"

    return (
        "<table id=fleet><thead><tr><th>state</th><th>bus</th><th>running</th><th>km</th>"
        "<th>takeovers</th><th>spooled clips</th><th>updates</th></tr></thead><tbody>"
        + _rows(map(row, buses), 7, "no bus registered")
        + "</tbody></table>"
    )


def _tallies(tallies: list[VersionTally]) -> str:
    # Disengagements are the paper's events (a takeover after >= 3 s of cruise, held >= 2 s,
    # one clip each; the statuses' ``events``); every takeover (cruise -> off) is shown beside.
    def row(t: VersionTally) -> str:
        r = per_100km(t.events, t.km)
        if r.per_100km is None or r.low is None or r.high is None:
            rate = "<span class=muted>– (no km yet)</span>"
        else:
            rate = f"{r.per_100km:,.1f} <span class=muted>({r.low:,.1f}–{r.high:,.1f})</span>"
            if not r.meaningful:
                rate += f" <span class=muted>not yet meaningful (&lt; {MEANINGFUL_KM:g} km)</span>"
        return (
            f"<tr><td>{escape(t.version)}</td><td class=num>{t.buses}</td>"
            f"<td class=num>{t.km:.2f}</td><td class=num>{t.takeovers}</td>"
            f"<td class=num>{t.events}</td><td class=num>{rate}</td></tr>"
        )

    return (
        "<table id=per-version><thead><tr><th>version</th><th>buses</th><th>km</th>"
        "<th>takeovers</th><th>disengagements</th>"
        "<th>disengagements per 100 km (95 % interval)</th></tr></thead><tbody>"
        + _rows(map(row, tallies), 6, "no bus status received yet")
        + "</tbody></table>"
        + f"<div class=muted>Poisson 95 % intervals; a figure over less than {MEANINGFUL_KM:g} km"
        " is not yet meaningful. Disengagements are the paper's events (a takeover after"
        " &ge; 3 s of cruise, held &ge; 2 s: one clip each); takeovers count every switch to"
        " the driver.</div>"
    )


def _versions(rows: list[VersionRow]) -> str:
    def checks(v: VersionRow) -> str:
        if not v.checks:
            return "<span class=muted>–</span>"
        items = []
        for c in v.checks:
            mark = "<span class=ok>✓</span>" if c.passed else "<span class=bad>✗</span>"
            items.append(
                f"<li>{mark} {escape(c.name)}: {_fmt(c.candidate)} vs {_fmt(c.incumbent)}"
                f" <span class=muted>({escape(c.bound)})</span></li>"
            )
        return f"<ul class=checks>{''.join(items)}</ul>"

    def row(v: VersionRow) -> str:
        tags = " ".join(f"<span class=tag>{escape(a)}</span>" for a in v.aliases)
        cls = {"promoted": "ok", "rejected": "bad"}.get(v.decision, "muted")
        return (
            f"<tr class=version id='v-{escape(v.model_name)}-{v.version}'>"
            f"<td>{escape(v.model_name)} v{v.version} {tags}</td>"
            f"<td class=num>{'–' if v.parent_version is None else v.parent_version}</td>"
            f"<td>{_when(v.created_at)}</td><td class=num>{v.clips}</td>"
            f"<td class={cls}>{escape(v.decision or 'not gated')}</td>"
            f"<td>{escape(v.reason)}{checks(v)}</td></tr>"
        )

    return (
        "<table id=versions><thead><tr><th>version</th><th>parent</th><th>created (UTC)</th>"
        "<th>clips</th><th>gate</th><th>figures (candidate vs incumbent, bound)</th></tr>"
        "</thead><tbody>" + _rows(map(row, rows), 6, "no model version yet") + "</tbody></table>"
    )


def _promotions(rows: list[PromotionEntry]) -> str:
    def row(p: PromotionEntry) -> str:
        frm = "–" if p.from_version is None else f"v{p.from_version}"
        to = "removed" if p.to_version is None else f"v{p.to_version}"
        return (
            f"<tr><td>{_when(p.at)}</td><td>{escape(p.model_name)}</td>"
            f"<td><span class=tag>{escape(p.alias)}</span></td><td>{frm} → {to}</td>"
            f"<td>{escape(p.actor)}</td><td>{escape(p.reason)}</td></tr>"
        )

    return (
        "<table id=promotions><thead><tr><th>at (UTC)</th><th>model</th><th>alias</th>"
        "<th>move</th><th>by</th><th>reason</th></tr></thead><tbody>"
        + _rows(map(row, rows), 6, "no promotion yet")
        + "</tbody></table>"
    )


def render_page(
    *,
    versions: list[VersionRow],
    promotions: list[PromotionEntry],
    buses: list[BusView],
    tallies: list[VersionTally],
    liveliness: bool,
) -> str:
    live = "" if liveliness else " <span class=muted>(no Zenoh link: online unknown)</span>"
    js = _JS % {"plot": PLOT_URL, "ms": REFRESH_S * 1000}
    return f"""<!doctype html>
<html lang=en><head><meta charset=utf-8><title>DTCCL gate dashboard</title>
<meta name=viewport content="width=device-width, initial-scale=1"><style>{_CSS}</style></head>
<body>
<h1>DTCCL gate dashboard</h1>
<div class=muted>Model versions, the gate's figures, promotions and the fleet.
JSON: <a href="/models">/models</a>, <a href="/promotions">/promotions</a>,
<a href="/fleet">/fleet</a>, <a href="/fleet/versions">/fleet/versions</a>,
<a href="/docs">/docs</a>.</div>
<div class=grid>
<section><h2>Fleet{live}</h2>{_fleet(buses)}
<h2>Per version</h2>{_tallies(tallies)}</section>
<section><h2>Takeovers per 100 km</h2>
<img id=plot src="{PLOT_URL}" alt="disengagements per 100 km over time" width=800 height=320>
</section></div>
<h2>Model versions</h2>{_versions(versions)}
<h2>Promotion history</h2>{_promotions(promotions)}
<script>{js}</script>
</body></html>
"""


def embed_plot(html: str, png: bytes) -> str:
    """The page with its plot inline (a ``data:`` URI), for a copy saved to disk: a saved page
    has no server to fetch ``PLOT_URL`` from (its refresh script then fails quietly and keeps
    the embedded picture)."""
    uri = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
    target = f'<img id=plot src="{PLOT_URL}"'
    if target not in html:
        raise ValueError("the page has no plot to embed")
    return html.replace(target, f'<img id=plot src="{uri}"', 1)


def render_login(error: str = "") -> str:
    """The login form: a viewer (or operator) token, posted to ``/login``; ``error``: why
    the last one was refused (escaped)."""
    why = f"<p class=bad>{escape(error)}</p>" if error else ""
    return f"""<!doctype html>
<html lang=en><head><meta charset=utf-8><title>DTCCL gate: sign in</title>
<meta name=viewport content="width=device-width, initial-scale=1"><style>{_CSS}</style></head>
<body>
<h1>DTCCL gate dashboard</h1>
<p class=muted>Reading this service needs a viewer token
(<code>python -m services.registry token create NAME --role viewer</code>).</p>{why}
<form method=post action="/login">
<label>Token <input name=token type=password autocomplete=current-password size=48 required>
</label> <button type=submit>Sign in</button></form>
</body></html>
"""


__all__ = ["PLOT_URL", "REFRESH_S", "embed_plot", "render_login", "render_page"]
