"""The split of a dataset folder: cap, split, and the events table, registry and report it writes."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc

from rotr_data.canonical.io import read_table, sha256_file, write_json, write_table
from rotr_data.mining.schema import EVENTS
from rotr_data.splitting.assign import assign_splits, cap_events
from rotr_data.splitting.config import REGISTRY, SplitConfig
from rotr_data.splitting.places import intersection_strata, same_place_groups


def run_split(dataset_dir: str, cfg: SplitConfig, event_files: list[str], *,
              registry_path: str | None = None) -> dict[str, Any]:
    """Cap, split and write ``DIR/events.parquet``, ``DIR/splits/registry.parquet`` and ``report.json``.

    ``event_files`` are the per-log files of the events stage (relative to DIR), in sorted log order.
    An existing registry (``registry_path``, default ``DIR/splits/registry.parquet``) is reused.
    """
    root = Path(dataset_dir)
    parts = [read_table(EVENTS, root / f) for f in event_files]
    events = pa.concat_tables(parts) if parts else EVENTS.schema.empty_table()
    capped_events, n_capped = cap_events(events, cfg)
    reg_file = Path(registry_path) if registry_path else root / "splits" / "registry.parquet"
    registry: dict[str, str] = {}
    if reg_file.exists():
        reg = read_table(REGISTRY, reg_file)
        registry = dict(zip(reg.column("intersection_id").to_pylist(), reg.column("split").to_pylist()))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        same = same_place_groups(dataset_dir, pc.unique(capped_events.column("map_id")).to_pylist())
        strata = intersection_strata(root, capped_events, cfg.stratify_by) if cfg.stratify_by else None
        res = assign_splits(capped_events, cfg, registry, same_place=same, stratum_of=strata,
                            registry_path=str(reg_file), dataset_dir=str(dataset_dir))
    res.report["same_place_pairs"] = len(same)
    res.report["capped"] = n_capped
    res.report["config"] = cfg.to_json()
    out_events = root / "events.parquet"
    rows = write_table(EVENTS, res.events, out_events)
    reg_tab = pa.table({"intersection_id": list(res.registry), "split": list(res.registry.values())})
    write_table(REGISTRY, reg_tab, root / "splits" / "registry.parquet")
    write_json(root / "splits" / "report.json", res.report)
    return {
        "events": {"path": "events.parquet", "rows": rows, "sha256": sha256_file(out_events)},
        "registry": {"path": "splits/registry.parquet", "rows": reg_tab.num_rows,
                     "sha256": sha256_file(root / "splits" / "registry.parquet")},
        "report": res.report,
        "warnings": [str(w.message) for w in caught],
    }
