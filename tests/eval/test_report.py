"""The table against the paper's lab numbers, on a hand-made summary."""
from __future__ import annotations

import pytest

from dlo_jax.eval import report


def _figures(**kw):
    f = {"task": "u_shape", "n_trials": 100, "n_success": 85, "success_rate": 0.85,
         "n_held_success": 80, "held_success_rate": 0.8, "mean_time_s": 12.34, "min_time_s": 1.2, "max_time_s": 77.0,
         "controller": {"name": "paper_exp"}, "observation": {"kind": "markers"}}
    return f | kw


def test_wilson_interval_matches_the_hand_computed_bounds():
    # 17/20: centre (0.85 + 1.96^2/40) / (1 + 1.96^2/20) = 0.79361, half-width 0.15403
    lo, hi = report.wilson_interval(17, 20)
    assert (lo, hi) == pytest.approx((0.63958, 0.94764), abs=1e-4)
    # 0/20: [0, (1.96^2/20) / (1 + 1.96^2/20)] = [0, 0.16113]
    assert report.wilson_interval(0, 20) == pytest.approx((0.0, 0.16113), abs=1e-4)
    assert report.wilson_interval(20, 20)[1] == 1.0


def test_lab_table_sets_the_run_beside_the_paper(tmp_path):
    name = report.write_lab_table("lab_2d_cable", _figures(), 90.0, tmp_path)
    text = (tmp_path / name).read_text()
    assert name == "lab_table.md" and text.startswith("# lab_2d_cable: task u_shape, controller "
                                                     "paper_exp, observation markers")
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[2:4]]
            for r in text.splitlines() if r.startswith("| ") and "dlo_jax" not in r}
    assert rows["trials"] == ["100", "20"]
    assert rows["time limit [s]"] == ["90", "90"]
    # 85/100: Wilson 76.7-90.7 %; the paper's 17/20: 64.0-94.8 %
    assert rows["first-crossing success rate (95 % Wilson interval)"] == ["85 % (77-91 %)",
                                                                         "85 % (64-95 %)"]
    # held first, with its interval: 80/100 is centre (0.8 + 1.96^2/200) / (1 + 1.96^2/100)
    # = 0.7889, half-width 1.96 sqrt(0.0016 + 1.96^2/40000) / 1.0384 = 0.0777
    assert rows["held success rate (95 % Wilson interval)"] == ["80 % (71-87 %)", "-"]
    names = list(rows)
    assert names.index("held success rate (95 % Wilson interval)") < names.index(
        "first-crossing success rate (95 % Wilson interval)")
    assert rows["mean time to success [s]"] == ["12.3", "15.7"]
    assert rows["fastest success [s]"] == ["1.2", "2.1"]
    assert rows["slowest success [s]"] == ["77.0", "45.2"]
    wire = report.lab_table("lab_wire", _figures(n_success=0, success_rate=0.0, n_held_success=0,
                                                 held_success_rate=0.0, mean_time_s=None,
                                                 min_time_s=None, max_time_s=None), 90.0)
    assert "| 0 % (0-4 %) | 60 % (39-78 %) |" in wire and "| - | 25.4 |" in wire
    assert "| 0 % (0-4 %) | - |" in wire


def test_failure_modes_have_no_paper_rate():
    assert report.paper_figures("u_shape", "lab_wire")["success_rate"] == 0.60
    assert report.paper_figures("wrong_start", "lab_wire") is None
    assert report.paper_figures("u_shape") == report.PAPER["u_shape"]
    text = report.lab_table("lab_wire", _figures(task="against_prebend"), 90.0)
    assert "gives no rate for the task against_prebend in its lab" in text
    # the console table shows the run's own paper figures: none for a failure mode
    assert report.format_table("against_prebend", _figures(paper=None)).splitlines()[-1].endswith(" -")


def test_the_headline_names_held_success_first_and_where_it_was_judged():
    text = report.format_table("u_shape", _figures(early_stop={"hold_s": 10.0}))
    first, rows = text.strip().splitlines()[0], text.strip().splitlines()[2:]
    assert first == ("u_shape: 80/100 held, 85/100 reached (held = within the tolerance "
                     "from the first crossing for 10 s (eval.early_stop_hold_s) or to the "
                     "trial's end)")
    assert "succeeded" not in text
    assert [r.split("  ")[0] for r in rows] == ["held success rate", "first-crossing success rate",
                                               "mean time to success [s]"]
    assert "the trial's end" in report.headline("u_shape", _figures(early_stop={"hold_s": None}))
    # a lab scenario is named before its task
    assert report.headline("u_shape", _figures(scenario="lab_wire")).startswith(
        "lab_wire (u_shape): 80/100 held, 85/100 reached")
    assert report.headline("u_shape", _figures(scenario="none")).startswith("u_shape: 80/100")
