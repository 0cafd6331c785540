"""The fleet recipe a user copies (README, docs/fleet-training.md) is the demo's fleet model."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from sfdia.demo.experiment import (
    FLEET_FAMILIES,
    FLEET_FEATURES,
    FLEET_REGIME,
    FLEET_REGIME_DWELL_S,
    FLEET_TARGET_HOURS,
    OURS_SELECT,
)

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


@pytest.mark.parametrize("doc", ["README.md", "docs/fleet-training.md"])
def test_the_documented_fleet_calibration_is_the_demos(doc):
    text = (ROOT / doc).read_text(encoding="utf-8").replace("\\\n", " ")
    lines = [ln for ln in text.splitlines()
             if ln.startswith("sfdia tune --model fleet-model")]
    assert len(lines) == 1, f"{doc}: one fleet calibration command expected"
    cmd = lines[0]
    assert "--adapted" in cmd and f"--target-hours {FLEET_TARGET_HOURS:g}" in cmd
    assert f"--regime {FLEET_REGIME[0]}={FLEET_REGIME[1]:g}" in cmd
    assert f"--regime-dwell {FLEET_REGIME_DWELL_S:g}" in cmd
    assert "--jump" not in cmd  # measured, not adopted (docs/fleet-training.md)
