"""The stats stage: the statistics report (:mod:`rotr_data.reporting.statistics`) and the dataset card
(:mod:`rotr_data.reporting.card`), written on the driver."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rotr_data.canonical.io import sha256_file
from rotr_data.executor import default_workers
from rotr_data.reporting.card import write_card
from rotr_data.reporting.statistics import write_report
from rotr_data.stages.base import Plan, StageContext, StageOutcome


def plan_stats(ctx: StageContext) -> Plan:
    """No partition tasks: the report reads the merged tables once, on the driver."""
    return Plan([], {})


def reduce_stats(ctx: StageContext, plan: Plan, results: list[list[Any]]) -> StageOutcome:
    """``stats/`` (report, plots, gallery) and the dataset card ``README.md``, then the ``stages.stats`` entry."""
    d = Path(ctx.dataset_dir)
    # The gallery beside the plots when the build may use a second core.
    write_report(d, parallel=min(ctx.executor.workers, default_workers()) > 1)
    write_card(d)  # DIR/README.md; not a manifest output (it reads the manifest)
    return StageOutcome({"outputs": [{"path": "stats/stats.json", "sha256": sha256_file(d / "stats" / "stats.json")}]})
