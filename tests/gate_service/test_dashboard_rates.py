"""The dashboard's per-100-km figures: km, a Poisson 95 % interval, 'not yet meaningful'
below the stated distance, takeovers called takeovers; a saved page carries its plot."""

from __future__ import annotations

import pytest
from scipy.stats import poisson

from services.fleet.monitor import VersionTally
from services.gate.page import PLOT_URL, embed_plot, render_page
from services.gate.rates import MEANINGFUL_KM, describe, per_100km, poisson_interval


@pytest.mark.parametrize("k", [0, 1, 3, 14, 100])
def test_the_interval_is_the_exact_poisson_one(k) -> None:
    low, high = poisson_interval(k)
    # Garwood: at the bounds the tail probabilities are exactly 2.5 %.
    assert poisson.cdf(k, high) == pytest.approx(0.025, abs=1e-9)
    if k:
        assert poisson.sf(k - 1, low) == pytest.approx(0.025, abs=1e-9)
    else:
        assert low == 0.0
    assert low <= k <= high


def test_a_rate_from_few_km_is_marked_and_its_interval_is_wide() -> None:
    # The demo's reading: 3 takeovers in 0.15 km.
    r = per_100km(3, 0.15)
    assert r.per_100km == pytest.approx(2000.0)
    assert r.low == pytest.approx(100 / 0.15 * poisson_interval(3)[0])
    assert r.high / r.low > 10 and not r.meaningful
    assert "not yet meaningful" in describe(r) and "in 0.15 km" in describe(r)
    assert per_100km(30, 60.0).meaningful and per_100km(30, MEANINGFUL_KM).meaningful
    assert "not yet" not in describe(per_100km(30, 60.0))
    assert per_100km(0, 0.0).per_100km is None and "no km" in describe(per_100km(0, 0.0))
    with pytest.raises(ValueError):
        poisson_interval(-1)


def _page(tallies) -> str:
    return render_page(versions=[], promotions=[], buses=[], tallies=tallies, liveliness=False)


def test_the_page_gives_km_interval_and_the_meaningful_mark() -> None:
    # (version, km, takeovers, buses, events): the rate is of the paper's events.
    html = _page([VersionTally("planner@2", 0.15, 5, 1, 3),
                  VersionTally("planner@1", 60.0, 45, 3, 30)])  # fmt: skip
    rows = [r.split("</tr>")[0] for r in html.split("<tr>")]
    short = next(r for r in rows if "planner@2" in r)
    long = next(r for r in rows if "planner@1" in r)
    assert "2,000.0" in short and "not yet meaningful" in short and "0.15" in short
    assert "50.0" in long and "not yet meaningful" not in long
    assert "<td class=num>45</td><td class=num>30</td>" in long  # takeovers, then events
    lo, hi = (100 / 60 * x for x in poisson_interval(30))
    assert f"({lo:,.1f}–{hi:,.1f})" in long
    assert "<th>takeovers</th><th>disengagements</th>" in html
    assert "disengagements per 100 km (95 % interval)" in html


def test_a_saved_page_embeds_its_plot() -> None:
    from services.gate.service import disengagement_plot

    png = disengagement_plot([])
    html = embed_plot(_page([]), png)
    assert f'src="{PLOT_URL}"' not in html
    assert 'src="data:image/png;base64,' in html
    with pytest.raises(ValueError, match="no plot"):
        embed_plot("<html></html>", png)
