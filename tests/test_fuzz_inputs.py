"""The bad-input campaign (scripts/fuzz_inputs.py) on a fixed sample, in this process."""

from __future__ import annotations

from collections import Counter

import pytest


@pytest.fixture(scope="module")
def fuzz(load_script):
    return load_script("fuzz_inputs")


def test_generator_is_deterministic_and_mixed(fuzz):
    a, b = fuzz.generate(40, seed=3), fuzz.generate(40, seed=3)
    assert [(c.argv, c.special, c.seed) for c in a] == [(c.argv, c.special, c.seed) for c in b]
    assert {c.kind for c in fuzz.generate(200, seed=0, families="cli")} == {
        "file", "yaml", "set", "flag"
    }
    assert {c.kind for c in fuzz.generate(300, seed=0)} == {
        "file", "yaml", "set", "flag", "folder", "concurrent", "signal", "viewer", "onboard",
        "wire",
    }


@pytest.mark.parametrize("seed", [0, 1])
def test_forty_inputs_are_rejected_cleanly_or_run(fuzz, seed):
    cases = fuzz.generate(40, seed, families="cli")
    outcomes = [fuzz.run_case_in_process(c, i) for i, c in enumerate(cases)]
    counts = Counter(o.verdict for o in outcomes)
    assert set(counts) <= {"rejected", "accepted"}, fuzz.report(outcomes)
    assert counts["rejected"] >= 20


def test_classification(fuzz, tmp_path):
    case = fuzz.Case("flag", "x", ["validate", "s.yaml"])
    (tmp_path / "work").mkdir()
    assert fuzz.classify(case, None, "", "", tmp_path).verdict == "hang"
    tb = "Traceback (most recent call last):\n  File x\nValueError: y\n"
    assert fuzz.classify(case, 1, tb, "", tmp_path).verdict == "traceback"
    assert fuzz.classify(case, 2, "error: bad\n", "", tmp_path).verdict == "rejected"
    assert fuzz.classify(case, 2, "a\nb\nc\n", "", tmp_path).verdict == "messy"
    assert fuzz.classify(case, 1, "error: failed\n", "", tmp_path).verdict == "failed"
    assert fuzz.classify(case, 0, "", "ok", tmp_path).verdict == "accepted"
    must = fuzz.Case("file", "nan", ["validate", "s.yaml"], must_reject=True)
    assert fuzz.classify(must, 0, "", "ok", tmp_path).verdict == "nonsense"
    (tmp_path / "escaped").mkdir()  # written beside the work folder
    assert fuzz.classify(case, 0, "", "ok", tmp_path).verdict == "nonsense"


def test_the_onboard_api_and_the_ros_wire_hold(fuzz):
    cases = [c for c in fuzz.generate(400, seed=5) if c.kind in ("onboard", "wire")]
    outcomes = [fuzz.run_in_process(c) for c in cases]
    counts = Counter(o.verdict for o in outcomes)
    assert set(counts) <= {"rejected", "accepted"}, fuzz.report(outcomes)
    assert len(cases) >= 100 and counts["rejected"] >= 50


def test_damaged_folders_and_viewer_flags_are_refused_cleanly(fuzz):
    cases = [c for c in fuzz.generate(120, seed=2) if c.kind in ("folder", "viewer")][:10]
    outcomes = [fuzz.run_case_in_process(c, i) for i, c in enumerate(cases)]
    counts = Counter(o.verdict for o in outcomes)
    assert set(counts) <= {"rejected", "accepted"}, fuzz.report(outcomes)


@pytest.mark.slow
def test_a_long_campaign_over_every_family(fuzz):
    """1,000 in-process inputs of the onboard API and the ROS wire, and 100 of every family
    through the command line (scripts/fuzz_inputs.py --families all)."""
    inproc = ["--families", "inproc", "--count", "1000", "--seed", "21", "--jobs", "1"]
    assert fuzz.main(inproc) == 0
    assert fuzz.main(["--count", "100", "--seed", "22", "--timeout", "300", "--jobs", "2"]) == 0
