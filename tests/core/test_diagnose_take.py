"""scripts/diagnose_take.py on the bundled sample: the figures it reports are consistent."""
from __future__ import annotations

import json
from pathlib import Path

from scripts import diagnose_take

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "walk.bvh"


def test_diagnose_bundled_walk(tmp_path, capsys):
    out = tmp_path / "d.json"
    assert diagnose_take.main([str(SAMPLE), "--json", str(out)]) == 0
    (d,) = json.loads(out.read_text())
    assert d["frames"] > 300 and 0 < d["knee_error_m"] < 0.12
    ang = d["median_angle_error_deg"]
    assert ang["LeftLowerLeg"] < 2.0 and ang["RightLowerLeg"] < 2.0   # the sensors measure the lower legs
    assert ang["LeftUpperLeg"] > ang["LeftLowerLeg"]                  # the thighs are estimated
    assert d["still_frames"] + (d["knee_error_moving_m"] is not None) >= 1
    assert "walk.bvh" in capsys.readouterr().out
