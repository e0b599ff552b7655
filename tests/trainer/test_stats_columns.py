"""The statistics behind the paper table (services/trainer/stats.py): means with Student-t
intervals over seeds, the x100 cells and the headline's relative gains, on hand values."""

from __future__ import annotations

import math

import pytest

from services.trainer.stats import COLUMNS, fmt_x100, mean_ci, relative_gain

# Student-t quantiles t(0.975, df) from the tables: df 1 -> 12.7062047, df 2 -> 4.3026527.
T975_DF1, T975_DF2 = 12.706204736174705, 4.302652729749464


def test_relative_gain_is_over_the_old_value() -> None:
    # The paper's DTCCL vs pre-trained: (69.66 - 44.56) / 44.56 = 56.33 %, not
    # (69.66 - 44.56) / 69.66 = 36.03 % (divided by the new value).
    assert relative_gain(0.6966, 0.4456) == pytest.approx(56.3285, abs=1e-4)
    assert relative_gain(0.6966, 0.5153) == pytest.approx(35.1834, abs=1e-4)  # vs Direct IL
    # Doubling is +100 %, halving -50 %: a gain and a loss are not symmetric.
    assert relative_gain(0.8, 0.4) == pytest.approx(100.0)
    assert relative_gain(0.2, 0.4) == pytest.approx(-50.0)
    assert relative_gain(0.4, 0.4) == 0.0


@pytest.mark.parametrize(("new", "old"), [(None, 0.5), (0.5, None), (0.5, 0.0), (None, None)])
def test_relative_gain_is_none_when_undefined(new, old) -> None:
    assert relative_gain(new, old) is None


def test_mean_ci_of_three_seeds() -> None:
    # [0.1, 0.2, 0.3]: mean 0.2, sample sd 0.1, half-width t(0.975, 2) * 0.1 / sqrt(3).
    cell = mean_ci([0.1, 0.2, 0.3])
    half = T975_DF2 * 0.1 / math.sqrt(3)  # 0.24841
    assert cell["n"] == 3 and cell["values"] == [0.1, 0.2, 0.3]
    assert cell["mean"] == pytest.approx(0.2, abs=1e-15)
    assert cell["ci95"] == pytest.approx([0.2 - half, 0.2 + half], abs=1e-12)


def test_mean_ci_of_two_seeds_and_other_levels() -> None:
    # [0.5, 0.7]: mean 0.6, sd sqrt(0.02) = 0.141421, half t(0.975, 1) * sd / sqrt(2) = 1.27062.
    cell = mean_ci([0.5, 0.7])
    assert cell["ci95"] == pytest.approx([0.6 - 0.1 * T975_DF1, 0.6 + 0.1 * T975_DF1], abs=1e-9)
    # A 50 % interval with one degree of freedom: t(0.75, 1) = 1 -> half = sd / sqrt(2) = 0.1.
    assert mean_ci([0.5, 0.7], level=0.5)["ci95"] == pytest.approx([0.5, 0.7], abs=1e-12)


def test_mean_ci_keeps_only_finite_values() -> None:
    # None, NaN and inf are left out (a seed that failed, an invalid metric): [0.4, 0.6] left.
    cell = mean_ci([0.4, None, float("nan"), 0.6, math.inf])
    assert cell["n"] == 2 and cell["values"] == [0.4, 0.6]
    assert cell["mean"] == pytest.approx(0.5)
    one = mean_ci([None, 0.25])
    assert one == {"mean": 0.25, "ci95": None, "n": 1, "values": [0.25]}
    assert mean_ci([None, float("nan")]) == {"mean": None, "ci95": None, "n": 0, "values": []}
    # Identical seeds: a zero-width interval, not NaN.
    assert mean_ci([0.3, 0.3])["ci95"] == pytest.approx([0.3, 0.3])


def test_cells_are_x100_with_the_half_width() -> None:
    assert fmt_x100({"mean": 0.56334, "ci95": [0.54334, 0.58334]}) == "56.3 ± 2.0"
    assert fmt_x100({"mean": 0.4456, "ci95": None}) == "44.6"
    assert fmt_x100({"mean": 1.0}) == "100.0"
    assert fmt_x100({"mean": None, "ci95": None}) == "-"
    assert fmt_x100(mean_ci([0.1, 0.2, 0.3])) == f"20.0 ± {100 * T975_DF2 * 0.1 / 3**0.5:.1f}"


def test_the_columns_are_the_papers_in_order() -> None:
    assert [c for c, _ in COLUMNS] == [
        "Score", "Collisions", "Drivable", "Direction", "TTC", "Comfort", "Speed", "Progress"
    ]  # fmt: skip
    assert dict(COLUMNS)["TTC"] == "time_to_collision_within_bound"
    assert dict(COLUMNS)["Collisions"] == "no_ego_at_fault_collisions"
