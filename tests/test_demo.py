"""The demo's own stability warnings: the expected ones explained in one line, the rest shown."""

from drumlig.demo import EXPECTED_WARNINGS, expected_warnings


def test_overlap_warnings_are_explained_once_and_others_kept():
    warnings = [
        "largest particle-particle overlap is 1.89 % of the mean diameter (overlap_max_fraction 1 %)",
        "largest particle-drum overlap is 4.43 % of the mean diameter (overlap_max_fraction 1 %)",
        "3 atoms lost during rotation (200 -> 197)",
    ]
    unexpected, explained = expected_warnings(warnings)
    assert unexpected == ["3 atoms lost during rotation (200 -> 197)"]
    assert explained == {"overlap": EXPECTED_WARNINGS["overlap"]}
    assert "\n" not in explained["overlap"] and "1e5 Pa" in explained["overlap"]
    assert expected_warnings([]) == ([], {})


def test_the_demo_skips_the_spin_up_and_analyses_two_revolutions():
    """Two analysed revolutions give the regime call its spread; the first, the spin-up from
    rest, is skipped by the analysis and left out of the stability check's kinetic-energy drift
    (which compares the last two)."""
    from drumlig.demo import demo_scene

    n = demo_scene().numerics
    assert n.transient_revolutions == 1.0 and n.revolutions - n.transient_revolutions == 2.0
