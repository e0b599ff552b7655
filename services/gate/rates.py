"""Rates per 100 km with their uncertainty: what the dashboard may claim from a few km.

A count of rare events over a distance is Poisson; ``per_100km`` gives the rate, its exact
(Garwood) 95 % interval — ``chi2.ppf(0.025, 2k) / 2`` to ``chi2.ppf(0.975, 2k + 2) / 2``
events, scaled to 100 km — and whether the distance is enough to read anything from it:
below ``MEANINGFUL_KM`` the figure is shown as *not yet meaningful* (3 events in 0.15 km is
"2,000 per 100 km" with an interval from 412 to 5,845: a sample that says nothing).
"""

from __future__ import annotations

from dataclasses import dataclass

MEANINGFUL_KM = 10.0  # km below which a per-100-km figure is marked not yet meaningful
LEVEL = 0.95


@dataclass(frozen=True)
class Rate:
    """``count`` events in ``km``; ``per_100km`` and its interval ``low``..``high`` (``None``
    without a distance); ``meaningful``: ``km >= MEANINGFUL_KM``."""

    count: int
    km: float
    per_100km: float | None
    low: float | None
    high: float | None
    meaningful: bool


def poisson_interval(count: int, level: float = LEVEL) -> tuple[float, float]:
    """The exact two-sided interval of a Poisson mean after observing ``count`` events."""
    from scipy.stats import chi2

    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    alpha = 1.0 - level
    low = 0.0 if count == 0 else float(chi2.ppf(alpha / 2, 2 * count)) / 2
    high = float(chi2.ppf(1 - alpha / 2, 2 * count + 2)) / 2
    return low, high


def per_100km(count: int, km: float, *, meaningful_km: float = MEANINGFUL_KM) -> Rate:
    """``count`` events over ``km`` as a rate per 100 km with its 95 % interval."""
    if km <= 0:
        return Rate(count, km, None, None, None, False)
    low, high = poisson_interval(count)
    scale = 100.0 / km
    return Rate(count, km, count * scale, low * scale, high * scale, km >= meaningful_km)


def describe(rate: Rate) -> str:
    """``12.3 (95 % 8.1–17.9) per 100 km in 48.2 km``, or the not-yet-meaningful form."""
    if rate.per_100km is None or rate.low is None or rate.high is None:
        return "– (no km yet)"
    text = (
        f"{rate.per_100km:,.1f} (95 % {rate.low:,.1f}–{rate.high:,.1f}) per 100 km "
        f"in {rate.km:,.2f} km"
    )
    if not rate.meaningful:
        text += f" — not yet meaningful (< {MEANINGFUL_KM:g} km)"
    return text


__all__ = ["LEVEL", "MEANINGFUL_KM", "Rate", "describe", "per_100km", "poisson_interval"]
