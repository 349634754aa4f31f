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
