"""The fleet recipe a user copies (README, docs/fleet-training.md) is the demo's fleet model."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from sfdia.demo.experiment import FLEET_FAMILIES, FLEET_FEATURES, OURS_SELECT

ROOT = Path(__file__).resolve().parents[2]


def _fleet_train_command(path: Path) -> str:
    """The `sfdia train fleet-train.parquet …` command of a document, continuation lines
    joined."""
    text = path.read_text(encoding="utf-8").replace("\\\n", " ")
    lines = [ln for ln in text.splitlines() if ln.startswith("sfdia train fleet-train.parquet")]
    assert len(lines) == 1, f"{path.name}: one fleet training command expected"
    return lines[0]


@pytest.mark.parametrize("doc", ["README.md", "docs/fleet-training.md"])
def test_the_documented_fleet_recipe_is_the_demos(doc):
    cmd = _fleet_train_command(ROOT / doc)
    assert re.findall(r"--feature (\S+)", cmd) == list(FLEET_FEATURES)
    fams = re.search(r"--family (\S+)", cmd)
    assert fams and tuple(fams.group(1).split(",")) == FLEET_FAMILIES
    assert f"--select {OURS_SELECT}" in cmd
    # the adapted calibration, and with it the adapted selection of every residual network
    assert "--adapted" in cmd and "--warmup-inputs" in cmd and "--own-history none" in cmd
