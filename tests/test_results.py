"""`slotctl report`: a results folder of stage outputs -> one table beside the paper's, and report.md."""

from __future__ import annotations

import json

from conftest import slotctl, slotctl_json


def test_report_from_stage_outputs(trained, dyn, small_dataset, tmp_path):
    r = tmp_path / "results"
    r.mkdir()
    data = small_dataset[0]
    ev = slotctl("evaluate", trained[0], data, "--split", "all", "--out", r / "eval-transport.png", "--json")
    (r / "eval-transport.json").write_text(ev.stdout)
    ev = slotctl("evaluate", dyn[0] / "gnn", data, "--split", "all", "--compare", dyn[0] / "mlp",
                 "--out", r / "rollout-error.png", "--json")
    (r / "eval-dynamics.json").write_text(ev.stdout)
    (r / "times").mkdir()
    (r / "times" / "eval-transport.s").write_text("12.5\n")
    out = slotctl_json("report", r)
    rows = {(t, m, k): v for t, m, k, v, _ in out["rows"]}
    transport = json.loads((r / "eval-transport.json").read_text())
    assert rows[("I", "SlotTransport", "miou")] == transport["miou"]
    assert rows[("I", "SlotAttention", "miou")] is None  # that stage did not run: reported as missing
    assert ("II", "SlotMLP", "mse_1step") in rows and out["times"]["eval-transport"] == 12.5
    md = (r / "report.md").read_text()
    assert "| I | SlotTransport | mIoU % |" in md and "![" in md and "93.4" in md  # measured beside the paper
    bad = slotctl("report", tmp_path / "nowhere", check=False)
    assert bad.returncode == 2 and "no such results folder" in bad.stderr


def test_the_report_says_when_the_budgets_differ():
    from slotctl.report import budgets

    s = {"train-transport": {"steps": 3776, "seconds": 840.1}, "train-slot-attention": {"steps": 560, "seconds": 120}}
    line = budgets(s)
    assert "SlotTransport 3776 steps in 840 s" in line and "Slot Attention 560 steps in 120 s" in line
    assert "not the method's alone" in line
    assert "differ" not in budgets({"train-transport": {"steps": 9, "seconds": 60},
                                    "train-slot-attention": {"steps": 8, "seconds": 60}})
    assert budgets({}) is None


def test_a_learning_curve_plots_against_its_steps():
    """Runs checked at different steps sit at their steps on one x axis: a run that stopped at half the steps of
    another ends mid-plot."""
    import numpy as np

    from slotctl.viz import line_plot

    img = line_plot({"short": [0.2, 0.6], "long": [0.1, 0.3]}, xs={"short": [0, 3000], "long": [0, 6000]})
    h, w, _ = img.shape
    left, right = 70, 20
    mid = left + (w - left - right) // 2
    coloured = lambda col: np.any(img[:, col].astype(int).std(axis=1) > 40)  # noqa: E731  a saturated pixel
    assert coloured(mid) and coloured(w - right - 1)
    short_end_rows = np.nonzero(img[:, mid].astype(int).std(axis=1) > 40)[0]
    long_end_rows = np.nonzero(img[:, w - right - 1].astype(int).std(axis=1) > 40)[0]
    assert short_end_rows.min() < long_end_rows.min()  # 0.6 at step 3000 drawn above 0.3 at step 6000


def test_a_band_shades_the_interval_behind_its_line():
    """The success-by-budget plot's 95 % intervals: pale between a series' low and high, white outside."""
    from slotctl.viz import line_plot

    img = line_plot({"rate": [50.0, 50.0]}, bands={"rate": ([20.0, 20.0], [80.0, 80.0])}, xlabel="push budget")
    plain = line_plot({"rate": [50.0, 50.0]}, xlabel="push budget")
    h, w, _ = img.shape
    col, top, bottom = w // 2, 30, 50
    ymax = 80.0 * 1.25
    row = lambda v: int(h - bottom - v / ymax * (h - top - bottom))  # noqa: E731
    inside, outside = row(65.0), row(90.0)
    assert (img[inside, col] < 250).any() and (plain[inside, col] == 255).all()  # shaded only where the band is
    assert (img[outside, col] == 255).all() and (img[inside, col] > 200).all()  # pale, and nothing above it
