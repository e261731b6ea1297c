"""The "Bad inputs tried" table of docs/bad-input.md: each bad input through the CLIs, what must happen, and what did.

    python bench/bad_inputs.py --data DATASET --work WORKDIR   # DATASET: a built tiny dataset
                                                               # (rotr-data build --recipe sample_world_tiny
                                                               # --out DATASET); WORKDIR is overwritten
    python bench/bad_inputs.py --work WORKDIR                  # builds the tiny dataset into WORKDIR first
    python bench/bad_inputs.py --smoke                         # the quick cases only (seconds, given --data)

Every case states what must happen (the exit status and the line the user sees, and for some a side effect
such as "the link's target is intact"), runs the command, and checks it. The table (case | expected |
observed | verdict) is printed as Markdown; the script exits 1 when any case is BAD.

A few cases need root on Linux (a small tmpfs for the full-disk case); without it they are listed as
"not run" with the reason, never dropped.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq

from rotr_data.manifest import MANIFEST_FILE, read_manifest, replace_entry, write_manifest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import mcapbuild as mb


def _cli(name: str) -> list[str]:
    """The console script beside this interpreter (a venv's, even when it is not activated), else on PATH."""
    beside = Path(sys.executable).parent / name
    return [str(beside)] if beside.exists() else [name]


RD = _cli("rotr-data")
RM = _cli("rotr-model")
TRAIN_TINY = ["--model", "gaussian", "--size", "tiny", "--epochs", "1", "--max-batches", "2"]


@dataclass
class Result:
    code: int
    stdout: str
    stderr: str

    def lines(self) -> list[str]:
        return [ln for ln in self.stderr.splitlines() if ln.strip()]

    def first(self) -> str:
        """The first ``error:``/``warning:`` line, else the last stdout line."""
        hits = [ln for ln in self.stderr.splitlines() if ln.startswith(("error:", "warning:"))]
        if hits:
            return hits[0]
        out = self.stdout.strip().splitlines()
        return out[-1] if out else ""


@dataclass
class Row:
    label: str
    expected: str
    observed: str
    ok: bool | None  # None: not run (with the reason in observed)


class Bench:
    def __init__(self, data: Path, work: Path) -> None:
        self.T = data
        self.W = work
        self.rows: list[Row] = []
        self._n = 0
        self.rows_last_line = ""
        self.last_stdout = ""

    # ---------------------------------------------------------------- helpers
    def fresh(self, stem: str) -> Path:
        self._n += 1
        return self.W / f"{stem}{self._n}"

    def run(self, args: list[str], *, cwd: Path | None = None, env: dict[str, str] | None = None,
            timeout_s: float = 600) -> Result:
        r = subprocess.run(args, capture_output=True, text=True, cwd=cwd or self.W, env=env, timeout=timeout_s)
        return Result(r.returncode, r.stdout, r.stderr)

    def short(self, text: str, limit: int | None = 230) -> str:
        """The line with the scratch folder's prefix dropped and the dataset's path as DATASET."""
        text = text.replace(str(self.W) + "/", "").replace(str(self.T) + "/", "DATASET/")
        text = text.replace(str(self.T), "DATASET")
        return text if limit is None or len(text) <= limit else text[:limit - 1] + "…"

    def case(self, label: str, expected: str, res: Result, *, code: int, pattern: str | None = None,
             one_line: bool = False, extra: Callable[[], tuple[bool, str]] | None = None) -> None:
        """Record one case: the exit status must be ``code``, the first error/warning line must match
        ``pattern``, stderr must be one line when ``one_line``, and ``extra`` (a side-effect check) must hold."""
        first = res.first()
        if pattern is None and code == 0 and res.code == 0 and res.stdout.strip():
            first = res.stdout.strip().splitlines()[-1]  # a success shows what it wrote, not a routine warning
        ok = res.code == code
        notes = []
        if pattern is not None and not re.search(pattern, self.short(first, None)):
            ok = False
            notes.append(f"line does not match /{pattern}/")
        if one_line and len(res.lines()) != 1:
            ok = False
            notes.append(f"{len(res.lines())} stderr lines")
        if "Traceback" in res.stderr:
            ok = False
            notes.append("traceback")
        if extra is not None:
            good, what = extra()
            ok = ok and good
            notes.append(what)
        observed = f"{res.code}: {self.short(first)}" + (f" ({'; '.join(notes)})" if notes else "")
        self.rows.append(Row(label, expected, observed, ok))

    def not_run(self, label: str, expected: str, why: str) -> None:
        self.rows.append(Row(label, expected, f"not run: {why}", None))

    def copy_dataset(self, name: str, *, shards: bool = True) -> Path:
        dst = self.W / name
        dst.mkdir(parents=True)
        for f in (MANIFEST_FILE, "events.parquet"):
            shutil.copy(self.T / f, dst / f)
        for f in ("canonical", "splits", "events", "stats", ".journal") + (("shards",) if shards else ()):
            if (self.T / f).exists():
                shutil.copytree(self.T / f, dst / f)
        return dst

    # ---------------------------------------------------------------- the cases
    def mcap_cases(self) -> None:
        W = self.W
        osm = sorted((self.T / "raw").rglob("*.osm"))[0]
        mcap = sorted((self.T / "raw/logs").glob("*.mcap"))[0]
        data = mcap.read_bytes()

        (W / "three.mcap").write_bytes(b"\x89MC")
        self.case("3-byte .mcap", "2, names the file: not an MCAP file",
                  self.run([*RD, "ingest", "autoware-mcap", "three.mcap", "-o", "o1", "-q"]),
                  code=2, pattern=r"^error: three\.mcap: not an MCAP file")
        att0 = next(o for o, op, _ in mb.records(data) if op == 9)
        (W / "cut.mcap").write_bytes(data[: att0 // 2])
        self.case("MCAP cut half-way through its messages", "2, byte offset and messages lost",
                  self.run([*RD, "ingest", "autoware-mcap", "cut.mcap", "-o", "o2", "-q"]),
                  code=2, pattern=r"^error: cut\.mcap: damaged MCAP: damaged at byte offset \d+")
        self.case("same, `--allow-partial`", "0, a warning with the damage",
                  self.run([*RD, "ingest", "autoware-mcap", "cut.mcap", "-o", "o3", "-q", "--allow-partial"]),
                  code=0, pattern=r"^warning: .*partial input: cut\.mcap: damaged at byte offset \d+")
        (W / "cutmap.mcap").write_bytes(data[: att0 + 2000])
        self.case("MCAP cut inside its attached map, `--allow-partial`", "0, a warning with the byte offset",
                  self.run([*RD, "ingest", "autoware-mcap", "cutmap.mcap", "-o", "o4", "-q", "--allow-partial"]),
                  code=0, pattern=r"^warning: .*cutmap\.mcap: damaged at byte offset \d+")
        # The attached map's bytes damaged in place (the record stays whole): its CRC no longer matches.
        dm = bytearray(data)
        o, _, ln = next(r for r in mb.records(data) if r[1] == 9)
        dm[o + 9 + ln // 2] ^= 0x40
        (W / "attach.mcap").write_bytes(bytes(dm))
        self.case("MCAP whose attached map has one flipped bit", "2, names the attachment; no 'offset None'",
                  self.run([*RD, "ingest", "autoware-mcap", "attach.mcap", "-o", "o4b", "-q"]),
                  code=2, pattern=r"^error: attach\.mcap: (?!.*offset None).*attach")
        from mcap.writer import CompressionType

        from rotr_data.ros2.mcapio import scan_mcap

        sc = scan_mcap(data)
        for comp, name in ((CompressionType.NONE, "plain.mcap"), (CompressionType.LZ4, "lz4.mcap")):
            mb.rewrite(W / name, sc, compression=comp, chunk_size=64 << 10, library="t")
        pl = bytearray((W / "plain.mcap").read_bytes())
        o, _, ln = next(r for r in mb.records(bytes(pl)) if r[1] == 6)
        pl[o + 9 + ln - 10] ^= 0x40
        (W / "flip.mcap").write_bytes(bytes(pl))
        self.case("one flipped bit in an uncompressed chunk", "2, chunk CRC mismatch, messages lost",
                  self.run([*RD, "ingest", "autoware-mcap", "flip.mcap", "--map", str(osm), "-o", "o5", "-q"]),
                  code=2, pattern=r"^error: flip\.mcap: damaged MCAP: .*chunk CRC mismatch")
        self.case("lz4-compressed chunks (not bad: must work)", "0",
                  self.run([*RD, "ingest", "autoware-mcap", "lz4.mcap", "--map", str(osm), "-o", "o6", "-q"]),
                  code=0, pattern=r"^manifest: ")

    def recipe_cases(self) -> None:
        for label, text, pat in (
                ("recipe `interpolate: 'no'`", "events:\n  interpolate: 'no'\n", r"events\.interpolate: .*boolean"),
                ("recipe `radius_m: true`", "events:\n  radius_m: true\n", r"events\.radius_m: .*number"),
                ("recipe `max_gap_s: -1`", "events:\n  max_gap_s: -1\n", r"events\.max_gap_s: .*greater than 0"),
                ("recipe `seed: 'abc'`", "split:\n  seed: 'abc'\n", r"split\.seed: .*integer"),
                ("recipe `test_intersections: \"m/1\"`", "split:\n  test_intersections: \"m/1\"\n",
                 r"split\.test_intersections: "),
                ("recipe misspelt key `histroy_s`", "events:\n  histroy_s: 2\n", r"events\.histroy_s: unknown field")):
            p = self.W / "r.yaml"
            p.write_text("recipe_version: 1\nname: r\nlicence: x\n" + text)
            self.case(label, "2, names the file, field and value",
                      self.run([*RD, "build", "--recipe", "r.yaml", "--out", "o7", str(self.T / "raw/logs")]),
                      code=2, pattern=r"^error: r\.yaml: " + pat, one_line=True)

    def osm_cases(self) -> None:
        osm = sorted((self.T / "raw").rglob("*.osm"))[0].read_text()
        (self.W / "lat.osm").write_text(osm.replace(' lat="', ' lat="x', 1))
        self.case("OSM node `lat=\"x10.0…\"` (not a number)", "2, names the node",
                  self.run([*RD, "ingest", "lanelet2", "lat.osm", "-o", "o8", "-q"]),
                  code=2, pattern=r"^error: lat\.osm: node \d+: lat=.* is not a finite number")
        (self.W / "enc.osm").write_text(osm.replace("encoding='UTF-8'", "encoding='TTF-8'", 1))
        self.case("OSM declaring `encoding='TTF-8'`", "2, the unknown encoding",
                  self.run([*RD, "ingest", "lanelet2", "enc.osm", "-o", "o9", "-q"]),
                  code=2, pattern=r"^error: enc\.osm: .*unknown encoding")

    def dataset_cases(self) -> None:
        W = self.W
        D = self.copy_dataset("ds")
        ok_ev = W / "ev_ok.parquet"
        shutil.copy(D / "events.parquet", ok_ev)
        e = pq.read_table(ok_ev)
        pq.write_table(e.rename_columns([c if c != "split" else "splitt" for c in e.column_names])
                       .replace_schema_metadata(e.schema.metadata), D / "events.parquet")
        self.case("events.parquet with a renamed column", "2, the schema difference",
                  self.run([*RD, "check", str(D)]), code=2, pattern=r"^error: ds/events\.parquet: schema differs")
        shutil.copy(ok_ev, D / "events.parquet")
        m = read_manifest(D)
        ras = m.stages.entry_json("rasterize")
        rel = ras["shards"]["train"][0]["path"]
        sh = D / rel
        b = bytearray(sh.read_bytes())
        b[len(b) // 2] ^= 1
        sh.write_bytes(bytes(b))
        self.case("shard with one flipped bit", "2, checksum mismatch with two different digests",
                  self.run([*RM, "eval", str(D), "--baseline", "linear", "--split", "train",
                            "--out", str(self.fresh("e")), "--quiet"]),
                  code=2, pattern=r"^error: shard ds/shards/train/train-00000\.arrow: checksum mismatch",
                  extra=lambda: self._digests_differ())
        shutil.copy(self.T / rel, sh)
        # The manifest's recorded digest wrong in its last hex digit only: the message must show the difference.
        ras3 = json.loads(json.dumps(ras))
        d0 = ras3["shards"]["train"][0]["sha256"]
        ras3["shards"]["train"][0]["sha256"] = d0[:-1] + ("0" if d0[-1] != "0" else "1")
        replace_entry(D, "rasterize", ras3)
        self.case("manifest sha256 of a shard wrong in its last digit", "2, the two digests shown differ",
                  self.run([*RM, "eval", str(D), "--baseline", "linear", "--split", "train",
                            "--out", str(self.fresh("e")), "--quiet"]),
                  code=2, pattern=r"checksum mismatch", extra=lambda: self._digests_differ())
        norm2 = m.stages.entry_json("normalize")
        norm2["config"]["align"] = "heading"
        replace_entry(D, "normalize", norm2)
        self.case("scales computed in another raster frame", "2, names both frames",
                  self.run([*RM, "eval", str(D), "--baseline", "linear", "--out", str(self.fresh("e")), "--quiet"]),
                  code=2, pattern=r"another raster frame")
        write_manifest(D, m)

    def _digests_differ(self) -> tuple[bool, str]:
        line = self.rows_last_line
        found = re.findall(r"\b[0-9a-f]{16,64}\b", line)
        if len(found) >= 2 and found[0] != found[1]:
            return True, "digests differ"
        return False, f"digests shown: {found}"

    def prediction_cases(self) -> None:
        W = self.W
        D = self.W / "ds"
        base = self.fresh("base")
        subprocess.run([*RM, "eval", str(D), "--baseline", "linear", "--split", "train", "--out", str(base),
                        "--quiet", "--boot", "20"], capture_output=True, check=True)
        g = pq.read_table(base / "predictions.parquet")
        names = g.column_names

        def col(t: pa.Table, name: str, values: list) -> pa.Table:  # type: ignore[type-arg]
            i = names.index(name)
            return t.set_column(i, name, pa.array(values, t.schema.field(name).type))

        def pe(label: str, t: pa.Table, expected: str, code: int, pattern: str, *extra: str) -> None:
            p = W / f"p{self._n}.parquet"
            pq.write_table(t, p)
            self.case(label, expected,
                      self.run([*RM, "eval", str(D), "--predictions", p.name, "--split", "train", "--out",
                                str(self.fresh("pe")), "--quiet", "--boot", "20", *extra]),
                      code=code, pattern=pattern)

        n = g.num_rows
        pe("predictions with negative probabilities", col(g, "prob", [-1.0] * n),
           "2, names the row and event", 2, r"^error: p\d+\.parquet: row 0 .*negative probability")
        d1 = g.slice(0, 1)
        d1 = col(d1, "prob", [d1.column("prob")[0].as_py() * 0.5])  # x, y and x_map, y_map agree
        pe("predictions with a conflicting duplicate row", pa.concat_tables([g, d1]),
           "2, names both rows", 2, r"^error: p\d+\.parquet: rows 0 and \d+ both give")
        xs = g.column("x").to_pylist()
        xs[3] = float("nan")
        pe("predictions with a NaN coordinate", col(g, "x", xs), "2, names the row", 2,
           r"^error: p\d+\.parquet: row 3 .*not finite")
        xs = g.column("x").to_pylist()
        xs[2] = 1e300
        pe("predictions with x = 1e300", col(g, "x", xs), "2, beyond the bound from the target", 2,
           r"^error: p\d+\.parquet: row 2 .*(km|beyond|far)")
        if "x_map" in names:
            xm = g.column("x_map").to_pylist()
            xm[1] = float("nan")
            pe("predictions with `x_map` NaN", col(g, "x_map", xm), "2, names the row and column", 2,
               r"^error: p\d+\.parquet: row 1 .*x_map")
            xm = g.column("x_map").to_pylist()
            xm[4] = xm[4] + 100.0
            pe("predictions whose `x_map` is 100 m from `x` after the event's transform", col(g, "x_map", xm),
               "2, the disagreement", 2, r"^error: p\d+\.parquet: row 4 .*x_map")
        first = g.column("event_id")[0].as_py()
        miss = g.filter(pa.array([e != first for e in g.column("event_id").to_pylist()]))
        pe("predictions missing one event", miss, "2, how many and --allow-missing", 2,
           r"^error: p\d+\.parquet: 1 of \d+ events .*--allow-missing")
        pe("same, `--allow-missing`", miss, "0", 0, r"wrote .*metrics\.json", "--allow-missing")

    def checkpoint_cases(self) -> None:
        W = self.W
        D = W / "ds"
        (W / "garbage.pt").write_bytes(os.urandom(3000))
        self.case("garbage `.pt` checkpoint", "2, one line, never suggests weights_only=False",
                  self.run([*RM, "eval", str(D), "--checkpoint", "garbage.pt", "--out", str(self.fresh("e")),
                            "--quiet"]),
                  code=2, pattern=r"^error: garbage\.pt: (?!.*weights_only=False)", one_line=True)
        f = W / "a_file"
        f.write_text("x")
        self.case("`rotr-model eval --out FILE`", "2, one line: --out must be a folder",
                  self.run([*RM, "eval", str(D), "--baseline", "linear", "--out", "a_file", "--quiet"]),
                  code=2, pattern=r"^error: .*a_file", one_line=True)
        self.case("`rotr-model train --out FILE`", "2, one line: --out must be a folder",
                  self.run([*RM, "train", str(D), *TRAIN_TINY,
                            "--out", "a_file", "--quiet"]),
                  code=2, pattern=r"^error: .*a_file", one_line=True)
        run1 = W / "run1"
        r1 = self.run([*RM, "train", str(D), *TRAIN_TINY,
                       "--out", "run1", "--quiet"])
        if r1.code != 0:
            self.case("two `rotr-model train` into one --out", "the first trains", r1, code=0)
        else:
            self.case("two `rotr-model train` into one --out", "2 for the second: it holds another run",
                      self.run([*RM, "train", str(D), *TRAIN_TINY,
                                "--out", "run1", "--quiet"]),
                      code=2, pattern=r"^error: .*run1", one_line=True)
        run2 = W / "run2"
        run2.mkdir()
        victim = W / "victim.txt"
        victim.write_text("data\n")
        (run2 / "epochs.csv").symlink_to(victim)
        self.case("`rotr-model train` with `epochs.csv` a link out of --out", "2, the link is refused; target intact",
                  self.run([*RM, "train", str(D), *TRAIN_TINY,
                            "--out", "run2", "--overwrite", "--quiet"]),
                  code=2, pattern=r"^error: .*epochs\.csv", extra=lambda: self._intact(victim))
        del run1

    def _unchanged(self, folder: Path, names: list[str]) -> tuple[bool, str]:
        have = sorted(p.name for p in folder.iterdir())
        return have == names, "outside folder unchanged" if have == names else f"outside folder CHANGED: {have[:4]}"

    def _intact(self, victim: Path) -> tuple[bool, str]:
        ok = victim.exists() and victim.read_text() == "data\n"
        return ok, "target intact" if ok else "target CHANGED"

    def link_cases(self) -> None:
        W = self.W
        # Lock file a link to a file outside the dataset.
        D = self.copy_dataset("lk")
        victim = W / "victim_lock.txt"
        victim.write_text("data\n")
        (D / ".rotr.lock").unlink(missing_ok=True)
        (D / ".rotr.lock").symlink_to(victim)
        self.case("`.rotr.lock` a link to a file outside", "2, the link is refused; target intact",
                  self.run([*RD, "stats", str(D)]), code=2, pattern=r"^error: .*\.rotr\.lock.*(link|symlink)",
                  extra=lambda: self._intact(victim))
        (D / ".rotr.lock").unlink()
        dangling = W / "made_by_lock"
        (D / ".rotr.lock").symlink_to(dangling)
        self.case("`.rotr.lock` a dangling link", "2; nothing created at the link's target",
                  self.run([*RD, "stats", str(D)]), code=2, pattern=r"^error: .*\.rotr\.lock",
                  extra=lambda: (not dangling.exists(), "target not created" if not dangling.exists()
                                 else "target CREATED"))
        (D / ".rotr.lock").unlink()
        # events/ a link to a folder outside the dataset.
        outside = W / "outside_events"
        outside.mkdir()
        (outside / "keep").write_text("data\n")
        shutil.rmtree(D / "events")
        (D / "events").symlink_to(outside)
        self.case("`events/` a link to a folder outside", "2, names the link; nothing written through it",
                  self.run([*RD, "events", str(D), "-q"]), code=2, pattern=r"^error: .*events.*(link|symlink)",
                  extra=lambda: self._unchanged(outside, ["keep"]))
        # shards/ a link.
        D = self.copy_dataset("lk2")
        outside_sh = W / "outside_shards"
        outside_sh.mkdir()
        shutil.rmtree(D / "shards")
        (D / "shards").symlink_to(outside_sh)
        self.case("`shards/` a link", "2, names the link; no `shards.tmp` left",
                  self.run([*RD, "rasterize", str(D), "-q", "-j", "1"]), code=2,
                  pattern=r"^error: .*shards.*(link|symlink)",
                  extra=lambda: self._no_tmp(D, outside_sh))

    def _no_tmp(self, d: Path, outside: Path) -> tuple[bool, str]:
        ok = not (d / "shards.tmp").exists() and not any(outside.iterdir())
        return ok, "no shards.tmp, nothing written outside" if ok else "shards.tmp LEFT or files written outside"

    def journal_link_case(self) -> None:
        W = self.W
        v2 = W / "v2"
        (v2 / "rasterize").mkdir(parents=True)
        (v2 / "rasterize" / "keep").write_text("data\n")
        D = W / "jl"
        D.mkdir()
        (D / ".journal").symlink_to(v2)
        self.case("`.journal` a link to a folder outside (tiny build)", "2, names the link; `keep` survives",
                  self.run([*RD, "build", "--recipe", "sample_world_tiny", "--out", str(D), "-q"]),
                  code=2, pattern=r"^error: .*\.journal.*(link|symlink)",
                  extra=lambda: ((v2 / "rasterize" / "keep").exists(), "keep survives"))

    def split_and_journal_cases(self) -> None:
        D = self.copy_dataset("rs")
        self.case("re-split `--test-fraction 0.5` with a registry", "0, a warning: why, and how to start afresh",
                  self.run([*RD, "split", str(D), "--test-fraction", "0.5"]), code=0,
                  pattern=r"^warning: .*test fraction.*registry")
        D2 = self.copy_dataset("gc")
        log = sorted((D2 / "canonical" / "logs").iterdir())[0]
        (log / "tracks.parquet").write_bytes(os.urandom(3000))
        self.case("garbage canonical `tracks.parquet`, then `events`", "2, names the file",
                  self.run([*RD, "events", str(D2), "-q"]), code=2, pattern=r"^error: .*tracks\.parquet")
        self.case("same, then `split`", "2, names the file",
                  self.run([*RD, "split", str(D2)]), code=2, pattern=r"^error: .*tracks\.parquet")

    def cli_cases(self) -> None:
        self.case("click option error (`build --workers 0`)", "2, one `error:` line",
                  self.run([*RD, "build", "--workers", "0", "--out", "x"]), code=2,
                  pattern=r"^error: .*--workers", one_line=True)
        self.case("unknown option (`rotr-model eval --frobnicate`)", "2, one `error:` line",
                  self.run([*RM, "eval", "x", "--frobnicate"]), code=2, pattern=r"^error: .*frobnicate",
                  one_line=True)
        self.case("missing dataset folder (`rotr-data stats nowhere`)", "2, one `error:` line",
                  self.run([*RD, "stats", "nowhere"]), code=2, pattern=r"^error: .*nowhere", one_line=True)

    def sumo_mismatch_case(self) -> None:
        from importlib.metadata import version

        fake = self.W / "fake_site"
        try:
            have = version("libsumo")
        except Exception:
            self.not_run("SUMO parts from different releases", "2, names the versions", "libsumo not installed")
            return
        parts = [int(x) for x in have.split(".")[:2]]
        other = f"{parts[0]}.{parts[1] - 1}.0"
        di = fake / f"libsumo-{other}.dist-info"
        di.mkdir(parents=True)
        (di / "METADATA").write_text(f"Metadata-Version: 2.1\nName: libsumo\nVersion: {other}\n")
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(fake), os.environ.get("PYTHONPATH", "")]))
        self.case(f"SUMO parts from different releases (libsumo {other} shadowing {have})",
                  "2, names each part's version",
                  self.run([*RD, "sample-world", str(self.W / "swm"), "--duration", "30s", "--networks", "1",
                            "--no-helsinki", "-q"], env=env),
                  code=2, pattern=r"^error: .*libsumo " + re.escape(other))

    def relative_build_case(self) -> None:
        scratch = self.W / "newcomer"
        scratch.mkdir()
        self.case("relative `--out` (tiny sample world, from a scratch folder)", "0, `data/t/manifest.json` written",
                  self.run([*RD, "build", "--recipe", "sample_world_tiny", "--out", "data/t", "-q"], cwd=scratch),
                  code=0, extra=lambda: ((scratch / "data/t/manifest.json").exists(), "manifest written"))
        # --out inside the input folder.
        inp = self.W / "in"
        shutil.copytree(self.T / "raw" / "logs", inp / "logs")
        shutil.copytree(self.T / "raw" / "maps", inp / "maps")
        self.case("`build IN --out IN/out`", "2, --out is inside an input",
                  self.run([*RD, "build", "in", "--out", "in/out", "-q"]), code=2,
                  pattern=r"^error: .*inside", one_line=True)
        # next-step commands for a folder with a space.
        sp = self.W / "with space"
        self.case("next-step commands for a folder with a space (tiny build)", "0, the printed paths are quoted",
                  self.run([*RD, "build", "--recipe", "sample_world_tiny", "--out", str(sp), "-q"]), code=0,
                  extra=lambda: self._quoted(sp))

    def _quoted(self, sp: Path) -> tuple[bool, str]:
        text = self.last_stdout
        ok = "rotr-data show '" in text and "with space" in text
        return ok, "quoted" if ok else "NOT quoted"

    def sigint_case(self) -> None:
        out = self.W / "int"
        proc = subprocess.Popen([*RD, "build", "--recipe", "sample_world_tiny", "--out", str(out), "-j", "1"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=self.W)
        # Interrupt once the ingest stage has begun writing (the sample world is generated by then), so that the
        # rerun has finished stages to reuse and unfinished ones to resume.
        deadline = time.monotonic() + 120
        while not (out / "canonical").exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        so, se = proc.communicate(timeout=120)
        res = Result(proc.returncode, so, se)
        self.case("SIGINT during a build (in its ingest stage)", "130, names the stage and says a rerun resumes",
                  res, code=130,
                  pattern=r"^error: interrupted during .*(rerun|resume)")
        self.case("same, rerun", "0, resumes; byte-identical to a clean build",
                  self.run([*RD, "build", "--recipe", "sample_world_tiny", "--out", str(out), "-q"]), code=0,
                  extra=lambda: self._identical(out, self.T))

    def full_disk_case(self) -> None:
        mnt = self.W / "small_disk"
        mnt.mkdir()
        if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(mnt)],
                                               capture_output=True).returncode != 0:
            self.not_run("full disk during `build`", "2, one line; the rerun is byte-identical",
                         "needs root to mount a 6 MB tmpfs")
            return
        try:
            out = mnt / "d"
            self.case("full disk during `build` (6 MB tmpfs)", "2, one `error:` line naming the file",
                      self.run([*RD, "build", "--recipe", "sample_world_tiny", "--out", str(out), "-q"]),
                      code=2, pattern=r"^error: \S+: (No space left|no space left)", one_line=True)
            subprocess.run(["mount", "-o", "remount,size=200m", str(mnt)], check=True)
            res = self.run([*RD, "build", "--recipe", "sample_world_tiny", "--out", str(out), "-q"])
            self.case("same, rerun after freeing space", "0, byte-identical to a clean build", res, code=0,
                      extra=lambda: self._identical(out, self.T))
        finally:
            subprocess.run(["umount", str(mnt)], capture_output=True)

    # ------------------------------------------------ what held before, and must keep holding
    def held_cases(self) -> None:
        """Refusals that already worked: a held lock, malicious pickles, damaged TFRecord/feather inputs."""
        W = self.W
        # A second run into a folder another process holds.
        D = self.copy_dataset("held")
        holder = subprocess.Popen(
            [sys.executable, "-c", "import sys, time; from rotr_data import lock; lock.acquire(sys.argv[1], "
             "command='holder'); print('held', flush=True); time.sleep(60)", str(D)],
            stdout=subprocess.PIPE, text=True)
        try:
            assert holder.stdout is not None
            holder.stdout.readline()
            self.case("a second run while another holds the folder's lock", "2, names the holder",
                      self.run([*RD, "stats", str(D)]), code=2, pattern=r"^error: .*(lock|held|holds)",
                      one_line=True)
        finally:
            holder.kill()
            holder.wait()
        # A malicious ScenarioNet pickle: its reduce would create `pwned`.
        marker = W / "pwned"
        evil = W / "sd_evil_v1_x.pkl"
        evil.write_bytes(b"cos\nsystem\n(S'touch " + str(marker).encode() + b"'\ntR.")
        self.case("malicious ScenarioNet pickle (its reduce calls os.system)", "2, refused unexecuted",
                  self.run([*RD, "ingest", "scenarionet", str(evil), "--out", str(self.fresh("pk")), "-q"]),
                  code=2, pattern=r"^error: .*sd_evil_v1_x\.pkl",
                  extra=lambda: (not marker.exists(), "not executed" if not marker.exists() else "EXECUTED"))
        # A malicious checkpoint: a pickle inside torch's zip container.
        marker_pt = W / "pwned_pt"
        code = ("import os, sys, torch\nclass E:\n    def __reduce__(self):\n        return (os.system, "
                "('touch ' + sys.argv[2],))\ntorch.save({'model': E()}, sys.argv[1])\n")
        subprocess.run([sys.executable, "-c", code, str(W / "evil.pt"), str(marker_pt)], check=True)
        self.case("malicious `.pt` checkpoint (its reduce calls os.system)", "2, refused unexecuted",
                  self.run([*RM, "eval", str(self.T), "--checkpoint", str(W / "evil.pt"), "--out",
                            str(self.fresh("ev")), "--quiet"]),
                  code=2, pattern=r"^error: .*evil\.pt(?!.*weights_only=False)", one_line=True,
                  extra=lambda: (not marker_pt.exists(), "not executed" if not marker_pt.exists() else "EXECUTED"))
        # A TFRecord whose length header promises more than the file holds, and one with a flipped bit.
        (W / "cut.tfrecord").write_bytes(struct.pack("<Q", 10_000) + b"\0" * 4 + os.urandom(40))
        self.case("TFRecord cut inside its first record", "2, names the file",
                  self.run([*RD, "ingest", "waymo-motion", str(W / "cut.tfrecord"), "--out", str(self.fresh("tf")),
                            "-q"]), code=2, pattern=r"^error: .*cut\.tfrecord")
        shared = Path(os.environ.get("ROTR_SHARED_DATA", Path(__file__).resolve().parents[1] / "../shared/data"))
        womd = shared / "waymo-motion" / "motion_data_one_scenario.tfrecord"
        if womd.exists():
            b = bytearray(womd.read_bytes())
            b[len(b) // 2] ^= 0x10
            (W / "flip.tfrecord").write_bytes(bytes(b))
            self.case("WOMD TFRecord with one flipped bit (shared sample)", "2, a CRC mismatch naming the file",
                      self.run([*RD, "ingest", "waymo-motion", str(W / "flip.tfrecord"), "--out",
                                str(self.fresh("tf")), "-q"]), code=2, pattern=r"^error: .*flip\.tfrecord")
        else:
            self.not_run("WOMD TFRecord with one flipped bit (shared sample)", "2, a CRC mismatch",
                         f"{womd} is absent")
        # An AV2 sensor log whose annotations feather is cut short (the shared sample, or a made-up one-lane log).
        log = W / "av2" / "adcf7d18-0510-35b0-a2fa-b4cea13a6d76"
        src = shared / "av2-sensor" / log.name
        if src.exists():
            shutil.copytree(src, log)
            ann = log / "annotations.feather"
            ann.write_bytes(ann.read_bytes()[: ann.stat().st_size // 2])
        else:
            # The map must pass (named as AV2 names it, one straight lane), so that the cut feather is what fails.
            (log / "map").mkdir(parents=True)
            pts = [{"x": 0.0, "y": y, "z": 0.0} for y in (-1.75, 0.0, 1.75)]
            lane = {"id": 1, "is_intersection": False, "lane_type": "VEHICLE", "successors": [], "predecessors": [],
                    "left_lane_mark_type": "NONE", "right_lane_mark_type": "NONE", "left_neighbor_id": None,
                    "right_neighbor_id": None, "centerline": [pts[1], {**pts[1], "x": 30.0}],
                    "left_lane_boundary": [pts[2], {**pts[2], "x": 30.0}],
                    "right_lane_boundary": [pts[0], {**pts[0], "x": 30.0}]}
            (log / "map" / f"log_map_archive_{log.name}____PIT_city_0.json").write_text(json.dumps(
                {"lane_segments": {"1": lane}, "drivable_areas": {}, "pedestrian_crossings": {}}))
            (log / "annotations.feather").write_bytes(b"ARROW1\0\0" + os.urandom(500))
            t_ns = pa.array([0, 100_000_000, 200_000_000], pa.int64())  # three poses at rest, so ingest gets this far
            feather.write_feather(pa.table({"timestamp_ns": t_ns, **{k: [float(k == "qw")] * 3 for k in
                                            ("qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")}}),
                                  log / "city_SE3_egovehicle.feather")
        self.case("AV2 sensor log whose `annotations.feather` is cut in half", "2, names the file",
                  self.run([*RD, "ingest", "av2-sensor", str(log), "--out", str(self.fresh("av")), "-q"]),
                  code=2, pattern=r"^error: .*annotations\.feather")

    def modes_case(self, out: Path) -> None:
        """Files 644 and folders 755 under umask 022 (this script runs every command with umask 022)."""
        bad = [f"{p.relative_to(out)} {oct(p.stat().st_mode & 0o777)}" for p in sorted(out.rglob("*"))
               if not p.is_symlink() and (p.stat().st_mode & 0o777) != (0o755 if p.is_dir() else 0o644)
               and p.name != ".rotr.lock"]
        self.rows.append(Row("file modes of a build under umask 022", "files 644, folders 755",
                             "all as expected" if not bad else f"{len(bad)} differ, e.g. {bad[:3]}", not bad))

    def kill9_case(self) -> None:
        out = self.W / "k9"
        proc = subprocess.Popen([*RD, "build", "--recipe", "sample_world_tiny", "--out", str(out), "-j", "1", "-q"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=self.W,
                                start_new_session=True)
        # Killed once the events stage has begun: ingest is journaled, events half done.
        deadline = time.monotonic() + 120
        while not (out / "events").exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        running = proc.poll() is None
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        res = self.run([*RD, "build", "--recipe", "sample_world_tiny", "--out", str(out), "-q"])

        def check() -> tuple[bool, str]:
            same, what = self._identical(out, self.T)
            return same and running, what + ("" if running else "; the build FINISHED before the kill")

        self.case("kill -9 during a build (in its events stage), then a rerun", "0, byte-identical to a clean build",
                  res, code=0, extra=check)

    def offline_case(self) -> None:
        """A whole tiny build in a network namespace with no interfaces: nothing may need the network."""
        if shutil.which("unshare") is None or subprocess.run(["unshare", "-n", "true"],
                                                             capture_output=True).returncode != 0:
            self.not_run("tiny build without any network", "0, byte-identical", "`unshare -n` is not permitted")
            return
        out = self.W / "offline"
        res = self.run(["unshare", "-n", *RD, "build", "--recipe", "sample_world_tiny", "--out", str(out), "-q"])
        self.case("tiny build without any network (`unshare -n`)", "0, byte-identical to a clean build", res,
                  code=0, extra=lambda: self._identical(out, self.T))

    def _identical(self, a: Path, b: Path) -> tuple[bool, str]:
        def digests(root: Path) -> dict[str, str]:
            skip = {"run.json", ".rotr.lock"}
            return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
                    for p in sorted(root.rglob("*")) if p.is_file() and p.name not in skip
                    and ".journal" not in p.parts}
        da, db = digests(a), digests(b)
        diff = sorted(k for k in set(da) | set(db) if da.get(k) != db.get(k))
        return (not diff), ("byte-identical" if not diff else f"{len(diff)} files differ, e.g. {diff[:3]}")


def main() -> None:
    ap = argparse.ArgumentParser(
        description="Run each bad input of docs/bad-input.md's 'Bad inputs tried' table through the CLIs and check "
                    "what must happen. Prints case | expected | observed | verdict; exits 1 if any is BAD.",
        epilog="example: python bench/bad_inputs.py --data /tmp/tiny --work /tmp/bad",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", nargs="?", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("workdir", nargs="?", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--data", type=Path, default=None,
                    help="a built tiny dataset (default: build one into WORK/tiny)")
    ap.add_argument("--work", type=Path, default=None, help="scratch folder, overwritten (default: a temp folder)")
    ap.add_argument("--smoke", action="store_true",
                    help="only the quick cases (no new sample-world builds, no training)")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    a = ap.parse_args()
    os.umask(0o022)  # the modes case checks what a normal umask gives
    data = a.data or a.dataset
    work = (a.work or a.workdir or Path(tempfile.mkdtemp(prefix="rotr_bad_"))).resolve()
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    if data is None:
        data = work / "tiny"
        subprocess.run([*RD, "build", "--recipe", "sample_world_tiny", "--out", str(data), "-q"], check=True)
        work_cases = work / "cases"
        work_cases.mkdir()
        work = work_cases
    b = Bench(data.resolve(), work)
    # Wrap run() so the digest and quoting checks can see the line and stdout of the case being recorded.
    orig_run = b.run

    def run(args: list[str], **kw: object) -> Result:
        res = orig_run(args, **kw)  # type: ignore[arg-type]
        b.rows_last_line = res.first()
        b.last_stdout = res.stdout
        return res

    b.run = run  # type: ignore[method-assign]
    t0 = time.perf_counter()
    b.cli_cases()
    b.mcap_cases()
    b.recipe_cases()
    b.osm_cases()
    b.dataset_cases()
    b.prediction_cases()
    b.link_cases()
    b.split_and_journal_cases()
    b.sumo_mismatch_case()
    b.held_cases()
    lz4_out = work / "o6"
    if lz4_out.exists():
        b.modes_case(lz4_out)
    if not a.smoke:
        b.checkpoint_cases()
        b.journal_link_case()
        b.relative_build_case()
        b.sigint_case()
        b.full_disk_case()
        b.kill9_case()
        b.offline_case()
    print("| case | expected | observed (exit: first `error:`/`warning:` line, or last output line) | verdict |")
    print("|---|---|---|---|")
    for r in b.rows:
        verdict = "not run" if r.ok is None else ("ok" if r.ok else "BAD")
        print(f"| {r.label} | {r.expected} | {r.observed.replace('|', '/')} | {verdict} |")
    bad = [r for r in b.rows if r.ok is False]
    print(f"\n{len(b.rows)} cases, {len(bad)} bad, {sum(r.ok is None for r in b.rows)} not run, "
          f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if a.json:
        a.json.write_text(json.dumps([r.__dict__ for r in b.rows], indent=1))
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
