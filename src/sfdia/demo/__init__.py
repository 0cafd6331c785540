"""``sfdia demo``: the seed's whole experiment on the built-in engine, with a report."""

from sfdia.demo.experiment import Demo, DemoConfig, DemoResult, failed_checks, summary_rows
from sfdia.demo.report import write_report

__all__ = ["Demo", "DemoConfig", "DemoResult", "failed_checks", "summary_rows", "write_report"]
