"""The dataset card: ``DIR/README.md``, written at the end of every build (after the statistics).

It is the entry point of a built dataset for someone who did not build it: what the dataset is, its sources
and licences (the most restrictive first, since it binds the whole dataset), the config it was built with,
counts per split, where everything lies, how to load it (a pyarrow snippet and the torch loader) and how to
cite the paper. It reads only ``manifest.json``, ``splits/report.json`` and ``stats/stats.json`` and holds no
absolute path or time, so the same dataset gives the same bytes wherever it is built.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rotr_data.canonical.io import atomic_write_bytes, read_json
from rotr_data.manifest import IngestEntry, Manifest, Stages, read_manifest

CARD_NAME = "README.md"

CITATION = """@inproceedings{hong2019rules,
  title     = {Rules of the Road: Predicting Driving Behavior with a Convolutional Model of Semantic Interactions},
  author    = {Hong, Joey and Sapp, Benjamin and Philbin, James},
  booktitle = {Proceedings of the IEEE/CVF Conference on Computer Vision and Pattern Recognition (CVPR)},
  pages     = {8454--8462},
  year      = {2019}
}"""


def licence_rank(licence: str) -> int:
    """0 = most restrictive. Unknown or unstated terms grant nothing, so they rank first; then non-commercial,
    then share-alike / no-derivatives, then attribution-only, then permissive and public-domain terms."""
    s = licence.lower()
    if not s.strip() or "unknown" in s or "proprietary" in s or "all rights reserved" in s:
        return 0
    if "nc" in s.replace("-", " ").split() or "non-commercial" in s or "noncommercial" in s:
        return 1
    if any(k in s for k in ("-sa", " sa ", "sharealike", "share-alike", "-nd", "gpl")):
        return 2
    if any(k in s for k in ("cc0", "public domain", "apache", "mit", "bsd", "pddl")):
        return 4
    return 3


def _licences(manifest: Manifest) -> list[dict[str, Any]]:
    """Distinct (licence, provenance) of the maps and logs, with what carries each, most restrictive first."""
    ing = manifest.stages.ingest or IngestEntry()
    rows: dict[tuple[str, str], dict[str, list[str]]] = {}
    for kind, items in (("maps", ing.maps), ("logs", ing.logs)):
        for x in items:
            key = (str(x.licence or ""), str(x.provenance or ""))
            rows.setdefault(key, {"maps": [], "logs": []})[kind].append(str(x.map_id or x.log_id))
    out = [{"licence": k[0], "provenance": k[1], **v} for k, v in rows.items()]
    return sorted(out, key=lambda r: (licence_rank(r["licence"]), r["licence"], r["provenance"]))


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]]


def _intro(manifest: Manifest, recipe: dict[str, Any], ras: dict[str, Any] | None) -> list[str]:
    """The title, what an event is, and the raster inputs."""
    lines: list[str] = []
    # Named by its recipe, not its folder: the card is the same wherever the dataset is built or moved.
    lines += [f"# `{recipe.get('name', 'rotr')}`: a Rules-of-the-Road behaviour-prediction dataset", ""]
    lines += [
        f"Built by rotr {manifest.rotr_version or ''} with the recipe "
        f"`{recipe.get('name', '?')}`. Each **event** is a 7.5 s window of a driving log around one target vehicle "
        "near an intersection: 2.5 s of history (the input) and 5 s of future (the label), as in \"Rules of the "
        "Road: Predicting Driving Behavior with a Convolutional Model of Semantic Interactions\" (Hong, Sapp, "
        "Philbin, CVPR 2019). Train, validation and test events come from **disjoint intersections**, so a model "
        "is tested on places it has never seen.",
        "",
    ]
    if ras:
        t = ras.get("tensor", {})
        cfg = ras.get("config", {})
        lines += [f"Inputs are the paper's rasters: {t.get('history_frames', '?')} frames x {t.get('channels', 20)} "
                  f"channels x {t.get('size_px', '?')} x {t.get('size_px', '?')} px over {cfg.get('extent_m', '?')} m "
                  f"(`{t.get('layout', '(T, C, H, W)')}`), centred on the target, frame `{cfg.get('align', 'map')}`; "
                  "targets are the future positions at t0 + "
                  f"{', '.join(f'{x:g}' for x in t.get('future_offsets_s', []))} s and their cells in a "
                  f"{' x '.join(str(x) for x in t.get('grid_shape', []))} grid.", ""]
    return lines


def _licence_section(manifest: Manifest) -> list[str]:
    """Every source and its licence, most restrictive first."""
    lines: list[str] = []
    lic = _licences(manifest)
    lines += ["## Sources and licences", ""]
    if lic:
        lines += [f"**The most restrictive terms bind the whole dataset: {lic[0]['licence']}.** Every source, most "
                  "restrictive first:", ""]
        lines += _table(["licence", "provenance", "maps", "logs"],
                        [[r["licence"], r["provenance"], str(len(r["maps"])), str(len(r["logs"]))] for r in lic])
    else:
        lines.append("No sources were recorded.")
    lines += ["", "The licence tag of its source is stored on every canonical log and map, on every event "
              "(`licence` column) and in `manifest.json` (`provenance`).", ""]
    return lines


def _splits_section(stats: dict[str, Any], split_rep: dict[str, Any], ras: dict[str, Any] | None) -> list[str]:
    """Events, intersections, logs, hours and shards per split, and the statistics' warnings."""
    lines: list[str] = []
    lines += ["## Splits", ""]
    pt = stats.get("paper_table", {})
    cov = (stats.get("coverage") or {}).get("per_split", {})
    shards = (ras or {}).get("shards", {})
    rows = []
    for s in ("train", "val", "test"):
        c = cov.get(s, {})
        n_sh = len(shards.get(s, []))
        mb = sum(int(x.get("bytes", 0)) for x in shards.get(s, [])) / 1e6
        rows.append([s, f"{pt.get(f'events.{s}', c.get('events', 0)):,}", str(pt.get(f"intersections.{s}", 0)),
                     str(c.get("logs", 0)), f"{c.get('window_hours', 0.0):.2f}", f"{n_sh}" + (f" ({mb:.1f} MB)" if n_sh
                                                                                               else "")])
    lines += _table(["split", "events", "intersections", "logs", "hours of event windows", "shards"], rows)
    if pt:
        lines += ["", f"In all: {pt.get('hours', 0):.2f} h of logs, {pt.get('logs', 0)} logs, "
                  f"{pt.get('maps', 0)} map(s), "
                  f"{pt.get('unique_vehicles', 0):,} vehicle tracks ({pt.get('tracks_over_3s', 0):,} observed for more "
                  "than 3 s)."]
    if split_rep:
        lines += ["", f"Test fraction {split_rep.get('test_fraction_achieved', 0):.3f} (target "
                  f"{split_rep.get('test_fraction_target', 0)}), split by "
                  f"`{split_rep.get('group_by', 'intersection')}`, "
                  f"{split_rep.get('capped', 0):,} events removed by the cap."]
    warns = stats.get("warnings", [])
    if warns:
        lines += ["", "Warnings from the statistics (details in `stats/report.html`):", ""]
        lines += [f"- {w['message']}" for w in warns]
    return lines


def _config_section(recipe: dict[str, Any], stages: Stages, split_rep: dict[str, Any],
                    ras: dict[str, Any] | None) -> list[str]:
    """The recipe as built."""
    lines: list[str] = []
    lines += ["", "## Config", "", "The recipe as built (defaults filled in; `manifest.json` holds it with every "
              "input's sha256 and every stage's outputs):", "", "```json"]
    cfg = {"recipe": recipe.get("name"), "licence": recipe.get("licence"),
           "sample_world": recipe.get("sample_world") or None,
           "events": (stages.entry_json("events") or {}).get("config", recipe.get("events")),
           "split": split_rep.get("config", recipe.get("split")),
           "rasterize": (ras or {}).get("config", recipe.get("rasterize"))}
    lines += [json.dumps({k: v for k, v in cfg.items() if v is not None}, indent=2, sort_keys=True), "```", ""]
    return lines


def _files_section() -> list[str]:
    """What the dataset folder holds."""
    lines: list[str] = []
    lines += ["## Files", "", "```",
              "README.md                this card",
              "stats/report.html        the statistics report (one self-contained page: tables, warnings, plots, "
              "split map, gallery)",
              "stats/stats.json         the same numbers, machine-readable",
              "events.parquet           one row per event with its split (schemas/events.v*.json)",
              "splits/registry.parquet  intersection -> split (reused when the dataset is rebuilt)",
              "shards/<split>/*.arrow   the rasterized events (schemas/shard.v1.json)",
              "canonical/               the canonical logs and maps every stage read",
              "manifest.json            the deterministic build record", "```", ""]
    return lines


def _loading_section(shards: dict[str, Any]) -> list[str]:
    """How to read the events and the shards, and the citation."""
    lines: list[str] = []
    first = next((x for s in ("train", "test", "val") for x in shards.get(s, [])), None)
    shard_path = first["path"] if first else "shards/train/train-00000.arrow"
    lines += ["## Loading", "", "Events need nothing but pyarrow (run from this folder):", "", "```python",
              "import pyarrow.parquet as pq",
              "events = pq.read_table(\"events.parquet\", filters=[(\"split\", \"=\", \"test\")])",
              "print(events.num_rows, events.column_names)", "```", "",
              "One shard row, with pyarrow and numpy only:", "", "```python",
              "import json, numpy as np, pyarrow as pa",
              f"table = pa.ipc.open_file(pa.memory_map(\"{shard_path}\")).read_all()",
              "meta = json.loads(table.schema.metadata[b\"rotr.shard\"])",
              "def get(name, row):",
              "    col, raw = meta[\"columns\"][name], table[name][row].as_py()",
              "    if col[\"encoding\"] == \"zstd\":",
              "        raw = pa.decompress(raw, int(np.prod(col[\"shape\"])), codec=\"zstd\", asbytes=True)",
              "    return np.frombuffer(raw, col[\"dtype\"]).reshape(col[\"shape\"])",
              "layers, future_xy = get(\"layers\", 0), get(\"future_xy\", 0)  # (1+T, H, W) uint8, (F, 2) float32 m",
              "```", "",
              "For training, the torch loader (`pip install 'rotr[torch]'`) reads the shards memory-mapped, checks "
              "their sha256 and applies the normalization scales of the manifest:", "", "```python",
              "from torch.utils.data import DataLoader",
              "from rotr_data.torch import ShardDataset, collate_compact, densify",
              "ds = ShardDataset(\".\", \"train\")",
              "loader = DataLoader(ds, batch_size=32, shuffle=True, collate_fn=collate_compact)",
              "batch = next(iter(loader))",
              "x = densify(batch)  # (B, T, 20, H, W) float32",
              "```", "",
              "Next steps: `rotr-data show . EVENT_ID -o event.png` draws an event; "
              "`rotr-model train . --model gaussian --out run/` trains the paper's model.", ""]
    lines += ["## Citation", "", "If you use this dataset, cite the paper whose protocol it follows:", "", "```bibtex",
              CITATION, "```", ""]
    return lines


def render_card(dataset_dir: Path) -> str:
    """The card's Markdown text (see the module docstring)."""
    d = Path(dataset_dir)
    manifest = read_manifest(d)
    stages = manifest.stages
    stats = read_json(d / "stats" / "stats.json") if (d / "stats" / "stats.json").exists() else {}
    split_rep = read_json(d / "splits" / "report.json") if (d / "splits" / "report.json").exists() else {}
    recipe = manifest.recipe.to_json()
    ras = stages.entry_json("rasterize")
    lines = _intro(manifest, recipe, ras)
    lines += _licence_section(manifest)
    lines += _splits_section(stats, split_rep, ras)
    lines += _config_section(recipe, stages, split_rep, ras)
    lines += _files_section()
    lines += _loading_section((ras or {}).get("shards", {}))
    return "\n".join(lines)


def write_card(dataset_dir: Path) -> Path:
    """Write ``DIR/README.md`` atomically and return its path."""
    d = Path(dataset_dir)
    out = d / CARD_NAME
    atomic_write_bytes(out, render_card(d).encode())  # a temporary file of its own: never through a link
    return out
