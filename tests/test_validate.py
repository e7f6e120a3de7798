"""Smoke test of jaxves.validate: one short preset at n = 16, report and figure written."""
import json
import os

from jaxves import validate


def test_validate_smoke(tmp_path):
    out = str(tmp_path / "validation")
    rows = validate.run_validation(["dc-beta2"], n=16, dt=0.1, fine_n=0, out=out, t_end=1.0, log=lambda s: None)
    assert len(rows) == 1
    row = rows[0]
    assert row["coarse"]["status"] == 0
    assert abs(row["coarse"]["t_last"] - 1.0) < 1e-9
    assert row["coarse"]["max_dA"] < 1e-2 and row["coarse"]["max_dV"] < 1e-2
    # over t in [0, 1] the DC beta = 2 vesicle is still prolate (POP needs t ~ 2): the check reports a
    # disagreement with the seed's full-run outcome, which the table marks as FINDING
    assert row["ok"] is False and "POP" in row["check"]
    report = open(os.path.join(out, "report.md")).read()
    assert "| dc-beta2 |" in report and "FINDING" in report
    assert os.path.exists(os.path.join(out, "dc-beta2_shapes.png"))
    assert os.path.exists(os.path.join(out, "arvst.png"))
    summary = json.load(open(os.path.join(out, "summary.json")))
    assert summary["settings"]["n"] == 16
