"""Benchmark of the storage tiers: bytes per frame and codec time, compact latents, and what
a small memory costs after sleep.

Reports, in one run:

1. Bytes per frame for each tier and codec (PNG as consolidation writes it, lossless WebP,
   lossy WebP and JPEG at three qualities, the latent vector as float32/float16/int8) on
   rendered 320×240 frames (an episode's ``raw.ltm``) and on the real 640×480 camera frames
   of Debian's ``visp-images-data`` (``mbt/cube``; skipped if the package is missing), with
   encode and decode time per frame (best of three runs) and the share of PNG's bytes.
2. With ``--encoder``: Eq. 3 (the latent filter) on the episode's latents stored as float32,
   float16 and int8+scale: how many decisions change.
3. With ``--encoder``: a 40 s memory recorded through ``--policy`` (default ``table1-16``)
   and slept with encoding, the encoder stored embedded, as float16 and by reference, against
   its raw images at the same kept share (target: at most 10 % more), without and with a
   tiers step, with the ledger's bytes per decision before sleep (hot SQLite rows and their
   index) and after it (packed chunks, format v3) and the seconds packing took; for the
   encoder by reference, where the file's bytes go (SQLite's ``dbstat`` per table and index,
   grouped: pages, payload, share of the kept raw bytes; free pages and the write-ahead log;
   the rows' bytes alone against the page structure), and every memory rewritten at 512 to
   4096-byte pages. ``--memory-only`` runs only this part (e.g. ``--episode data/t512``).
4. With ``--pack LTM``: the same ledger figures on a copy of any LTM (e.g. the 512 s memory
   of ``bench_viewer.py``): bytes per decision hot and packed, the writer's migration and the
   pack's seconds, and reading the whole ledger as columns before and after (a ratio).

Usage::

    .venv/bin/python benchmarks/bench_tiers.py [--episode DIR] [--encoder MODEL]
                                               [--frames N] [--json OUT] [--pack LTM]
                                               [--memory-only] [--encoder-storage HOW]
"""

from __future__ import annotations

import argparse
import glob
import json
import sqlite3
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.snapshot import FieldSpec
from robolethe.store import codec

ROOT = Path(__file__).resolve().parents[1]
VISP = "/usr/share/visp-images-data/ViSP-images/mbt/cube/*.pgm"
CAMERA = "Vision/ImageRGB/head_camera/rgb"
CODECS: list[tuple[str, str, int]] = [
    ("png (consolidation)", "png", 0),
    ("webp-lossless", "webp-lossless", 0),
    *[(f"webp q{q}", "webp", q) for q in (50, 75, 90)],
    *[(f"jpeg q{q}", "jpeg", q) for q in (50, 75, 90)],
]


def best_seconds(fn: Callable[[], Any], repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def episode_frames(ltm: Path, n: int) -> list[np.ndarray]:
    """``n`` head-camera frames spread over an episode's raw LTM."""
    from robolethe import open_ltm

    with open_ltm(ltm) as store:
        times = store.times(CAMERA)
        pick = times[np.linspace(0, len(times) - 1, min(n, len(times))).astype(int)]
        return [img for _, img in store.data_arrays(CAMERA, "image", pick.tolist())]


def visp_frames(n: int) -> list[np.ndarray]:
    import cv2

    files = sorted(glob.glob(VISP))
    step = max(1, len(files) // n)
    return [cv2.imread(f, cv2.IMREAD_UNCHANGED) for f in files[::step][:n]]


def codec_table(frames: list[np.ndarray], latent_dim: int) -> list[dict[str, Any]]:
    spec = FieldSpec("array", "|u1", tuple(frames[0].shape))
    rows = []
    png_bytes = None
    for label, name, quality in CODECS:
        q = quality or codec.DEFAULT_QUALITY
        blobs = [codec.encode_image(spec, f, name, q) for f in frames]
        enc = best_seconds(lambda name=name, q=q: [codec.encode_image(spec, f, name, q)
                                                   for f in frames])
        dec = best_seconds(lambda name=name, blobs=blobs: [codec.decode(spec, name, b)
                                                           for b in blobs])
        size = float(np.mean([len(b) for b in blobs]))
        png_bytes = png_bytes or size
        err = float(np.mean([np.abs(codec.decode(spec, name, b).astype(int) - f).mean()
                             for b, f in zip(blobs, frames, strict=True)]))
        rows.append({"codec": label, "tier": codec.tier_of(name), "bytes_per_frame": size,
                     "share_of_png": size / png_bytes, "encode_ms": 1e3 * enc / len(frames),
                     "decode_ms": 1e3 * dec / len(frames), "mean_abs_error": err})
    for dtype, itemsize in (("float32", 4), ("float16", 2), ("int8", 1)):
        size = latent_dim * itemsize + (8 if dtype == "int8" else 0)
        rows.append({"codec": f"latent {dtype} (d={latent_dim})", "tier": "latent",
                     "bytes_per_frame": float(size), "share_of_png": size / (png_bytes or 1),
                     "encode_ms": None, "decode_ms": None, "mean_abs_error": None})
    return rows


def print_table(title: str, rows: list[dict[str, Any]]) -> None:
    print(f"\n{title}")
    print(f"{'codec':<24} {'tier':<7} {'bytes/frame':>12} {'of PNG':>7} {'enc ms':>7} "
          f"{'dec ms':>7} {'|err|':>6}")
    for r in rows:
        enc = "-" if r["encode_ms"] is None else f"{r['encode_ms']:.2f}"
        dec = "-" if r["decode_ms"] is None else f"{r['decode_ms']:.2f}"
        err = "-" if r["mean_abs_error"] is None else f"{r['mean_abs_error']:.2f}"
        print(f"{r['codec']:<24} {r['tier']:<7} {r['bytes_per_frame']:>12,.0f} "
              f"{100 * r['share_of_png']:>6.1f}% {enc:>7} {dec:>7} {err:>6}")


def latent_decisions(frames_ltm: Path, model_path: Path) -> dict[str, Any]:
    """Eq. 3 on float32 latents of every episode frame against float16 and int8 copies."""
    from robolethe import open_ltm
    from robolethe.encoders.wae import TrainedEncoder
    from robolethe.offline.latent import LatentFilter

    model = TrainedEncoder.load(model_path)
    with open_ltm(frames_ltm) as store:
        images = np.stack([img for _, img in store.data_arrays(CAMERA, "image")])
    z = model.encode(images)
    out: dict[str, Any] = {"frames": len(z)}
    for a_min in (0.002, 0.005, 0.1):
        f = LatentFilter(a_min_latent=a_min)
        kept32, _ = f.judge(z, None)
        row = {"kept_float32": int(kept32.sum())}
        for dtype in ("float16", "int8"):
            back = np.stack([codec.unpack_latent(b, dtype, s)
                             for b, s in codec.pack_latents(z, dtype)])
            kept, _ = f.judge(back, None)
            row[f"kept_{dtype}"] = int(kept.sum())
            row[f"changed_{dtype}"] = int((kept != kept32).sum())
        out[f"a_min_latent={a_min:g}"] = row
    return out


def with_tiers(policy: str) -> Any:
    """``policy`` with a tiers step on its Vision rule: raw frames as lossless WebP, float16
    latents (what a small memory should use)."""
    from robolethe.policy import Policy

    pol = Policy.load(policy)
    text = pol.text.replace(f'name = "{pol.name}"', f'name = "{pol.name}+tiers"', 1)
    marker = '[[rule]]\nmatch = "Vision"\n'
    if marker not in text:
        raise SystemExit(f"{policy} has no Vision rule to add tiers to")
    head, tail = text.split(marker, 1)
    rest = tail.split("[[rule]]", 1)
    vision = rest[0].rstrip() + ('\n[rule.offline.tiers]\nraw_codec = "webp-lossless"\n'
                                 'latent_dtype = "float16"\n\n')
    return Policy.from_toml(head + marker + vision + ("[[rule]]" + rest[1] if len(rest) > 1
                                                      else ""))


def page_bytes(path: Path) -> dict[str, int]:
    """Bytes of the file's pages per table and index (SQLite's dbstat; empty without it)."""
    return {name: row["pages_bytes"] for name, row in file_breakdown(path).items()}


#: How :func:`file_breakdown`'s tables and indexes are grouped when printed.
GROUPS = {"blobs": "snapshot data", "sqlite_autoindex_blobs_1": "snapshot data",
          "snapshots": "snapshot index", "sqlite_autoindex_snapshots_1": "snapshot index",
          "latents": "latents", "ledger": "ledger", "ledger_entity_t": "ledger",
          "ledger_packed": "ledger", "ledger_packed_entity_t": "ledger",
          "sqlite_sequence": "ledger", "encoders": "encoder", "sqlite_autoindex_encoders_1":
          "encoder"}


def file_breakdown(path: Path) -> dict[str, dict[str, int]]:
    """Per table and index: pages, bytes of pages, payload (the bytes of its rows), unused
    bytes; plus ``"(free pages)"`` (pages deletions left) and ``"(write-ahead log)"``."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        page = con.execute("PRAGMA page_size").fetchall()[0][0]
        free = con.execute("PRAGMA freelist_count").fetchall()[0][0]
        try:
            rows = con.execute("SELECT name, count(*), sum(pgsize), sum(payload), sum(unused) "
                               "FROM dbstat GROUP BY name").fetchall()
        except sqlite3.Error:
            rows = []
    finally:
        con.close()
    out = {str(n): {"pages": int(c), "pages_bytes": int(b), "payload": int(p),
                    "unused": int(u)} for n, c, b, p, u in rows}
    out["(free pages)"] = {"pages": int(free), "pages_bytes": int(free * page), "payload": 0,
                           "unused": int(free * page)}
    wal = Path(f"{path}-wal")
    size = wal.stat().st_size if wal.exists() else 0
    out["(write-ahead log)"] = {"pages": 0, "pages_bytes": size, "payload": 0, "unused": 0}
    return out


def breakdown_lines(path: Path, target: float) -> tuple[dict[str, Any], list[str]]:
    """Where the file's bytes go, grouped, as shares of ``target`` (the kept raw bytes): a
    summary and the lines to print."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    page = con.execute("PRAGMA page_size").fetchall()[0][0]
    con.close()
    other = "other tables (schema, entities, marks, uses)"
    groups: dict[str, dict[str, int]] = {}
    for name, row in file_breakdown(path).items():
        special = name.startswith("(")
        g = groups.setdefault(GROUPS.get(name, name if special else other),
                              {"pages": 0, "pages_bytes": 0, "payload": 0, "trees": 0})
        for key in ("pages", "pages_bytes", "payload"):
            g[key] += row[key]
        g["trees"] += int(not special)
    size = path.stat().st_size
    payload = sum(g["payload"] for g in groups.values())
    trees = sum(g["trees"] for g in groups.values())
    lines = [f"      where the bytes go ({page}-byte pages, file {size:,} bytes = "
             f"{size / target:.3f}x of {target:,.0f}):",
             f"        {'part':<44} {'trees':>5} {'pages':>5} {'page bytes':>10} "
             f"{'payload':>8} {'of raw':>7}"]
    for name, g in sorted(groups.items(), key=lambda kv: -kv[1]["pages_bytes"]):
        lines.append(f"        {name:<44} {g['trees']:>5} {g['pages']:>5} "
                     f"{g['pages_bytes']:>10,} {g['payload']:>8,} "
                     f"{g['pages_bytes'] / target:>6.3f}x")
    lines.append(f"        payload alone (the rows' bytes, no pages) {payload:,} = "
                 f"{payload / target:.3f}x; page structure {size - payload:,} = "
                 f"{(size - payload) / target:.3f}x ({trees} tables and indexes, at least "
                 f"a page each: {trees * page:,})")
    return {"page_size": page, "groups": groups, "payload": payload, "trees": trees}, lines


#: Page sizes each slept memory is also measured at (rewritten copies).
PAGE_SIZES = (512, 1024, 2048, 4096)


def at_page_size(path: Path, page_size: int) -> int:
    """Bytes the same file takes rewritten with ``page_size``-byte pages (a copy)."""
    with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
        copy = Path(tmp) / "copy.ltm"
        src, dst = sqlite3.connect(f"file:{path}?mode=ro", uri=True), sqlite3.connect(copy)
        src.backup(dst)
        src.close()
        dst.execute("PRAGMA journal_mode = DELETE")
        dst.execute(f"PRAGMA page_size = {page_size}")
        dst.execute("VACUUM")
        dst.close()
        return copy.stat().st_size


def ledger_bytes(path: Path) -> dict[str, int]:
    """Decisions in the ledger (hot and packed) and the pages each part takes."""
    from robolethe.store import ledger_pack

    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        hot = len(ledger_pack.hot_rows(con, values=False))
        packed = sum(c.n for c in ledger_pack.chunk_records(con))
    finally:
        con.close()
    pages = page_bytes(path)
    return {"hot_rows": hot, "packed_rows": packed,
            "hot_bytes": pages.get("ledger", 0) + pages.get("ledger_entity_t", 0),
            "packed_bytes": pages.get("ledger_packed", 0)
            + pages.get("ledger_packed_entity_t", 0)}


def per_row(nbytes: int, rows: int) -> str:
    return f"{nbytes / rows:.1f}" if rows else "-"


def pack_copy(ltm: Path) -> dict[str, Any]:
    """Pack the ledger of a copy of ``ltm``: bytes per decision before and after, seconds."""
    from robolethe.store import SQLiteWriter, copy_ltm, open_ltm

    with tempfile.TemporaryDirectory(dir=ltm.parent) as tmp:
        path = Path(tmp) / ltm.name
        copy_ltm(ltm, path)  # SQLite's backup: the source is only read
        before = ledger_bytes(path)
        with open_ltm(path) as r:
            read_before = best_seconds(lambda: r.ledger_columns(values=False))
        t0 = time.perf_counter()
        w = SQLiteWriter(path, create=False)  # migrates an older file to format v3
        migrate_s = time.perf_counter() - t0
        try:
            t0 = time.perf_counter()
            report = w.pack_ledger()
            pack_s = time.perf_counter() - t0
            w.reclaim()
        finally:
            w.close()
        after = ledger_bytes(path)
        with open_ltm(path) as r:
            read_after = best_seconds(lambda: r.ledger_columns(values=False))
        return {"ltm": str(ltm), "before": before, "after": after, "migrate_s": migrate_s,
                "pack_s": pack_s, "rows_packed": report.rows, "chunks": report.chunks,
                "chunk_data_bytes": report.packed_bytes, "read_columns_before_s": read_before,
                "read_columns_after_s": read_after, "file_bytes_before": ltm.stat().st_size,
                "file_bytes_after": path.stat().st_size}


def print_pack(r: dict[str, Any]) -> None:
    b, a = r["before"], r["after"]
    rows = b["hot_rows"] + b["packed_rows"]
    print(f"\nledger of {r['ltm']}: {rows:,} decisions")
    print(f"  before: {b['hot_rows']:,} hot rows, {b['hot_bytes'] / 1e6:.2f} MB "
          f"({per_row(b['hot_bytes'], b['hot_rows'])} bytes/row with the (entity, t) index)")
    print(f"  after : {a['packed_rows']:,} packed in {r['chunks']} chunks, "
          f"{a['packed_bytes'] / 1e6:.3f} MB of pages ({per_row(a['packed_bytes'], rows)} "
          f"bytes/row; chunk data {per_row(r['chunk_data_bytes'], r['rows_packed'])} "
          f"bytes/row), {a['hot_rows']} hot")
    print(f"  file {r['file_bytes_before'] / 1e6:.2f} MB -> {r['file_bytes_after'] / 1e6:.2f} MB; "
          f"writer open (migration) {r['migrate_s']:.2f} s, pack {r['pack_s']:.2f} s; "
          f"whole ledger as columns: packed/hot read time "
          f"{r['read_columns_after_s'] / r['read_columns_before_s']:.2f}x")


def small_memory(episode: Path, model_path: Path, policy: Any,
                 storages: tuple[str, ...] = ("embed", "float16", "reference")
                 ) -> list[dict[str, Any]]:
    """A 40 s episode through ``policy`` and sleep, with each way of storing the encoder."""
    from robolethe import Memory, open_ltm
    from robolethe.episode import iter_episode
    from robolethe.offline.sleep import sleep

    with open_ltm(episode / "raw.ltm") as raw:
        raw_bytes = {str(e): raw.info(e).stored_nbytes for e in raw.entities()}
        raw_counts = {str(e): raw.count(e) for e in raw.entities()}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "online.ltm"
        with Memory(base, policy=policy) as mem:
            for eid, snap in iter_episode(episode):
                mem.commit(eid, snap.time_ns, snap.fields or {})
        hot = ledger_bytes(base)
        for storage in storages:
            path = Path(tmp) / f"{storage}.ltm"
            path.write_bytes(base.read_bytes())
            t0 = time.perf_counter()
            slept = sleep(path, policy, encoder=model_path, encoder_storage=storage,
                          progress=False)
            seconds = time.perf_counter() - t0
            packed = ledger_bytes(path)
            with open_ltm(path) as ltm:
                kept = {str(e): ltm.count(e) / raw_counts[str(e)] for e in ltm.entities()}
                stored = sum(ltm.info(e).stored_nbytes for e in ltm.entities())
            target = sum(raw_bytes[e] * kept[e] for e in kept)
            con = sqlite3.connect(path)
            weights = con.execute(
                "SELECT coalesce(sum(length(weights)), 0) FROM encoders").fetchone()[0]
            con.close()
            size = path.stat().st_size
            data = stored + weights  # snapshots' blobs and latents, and the encoder
            rows.append({"policy": getattr(policy, "name", policy),
                         "encoder_storage": storage, "file_bytes": size,
                         "stored_bytes": stored, "encoder_bytes": weights, "data_bytes": data,
                         "raw_at_kept_share": target, "ratio": data / target if target else None,
                         "file_ratio": size / target if target else None,
                         "file_bytes_at_4096": at_page_size(path, 4096),
                         "file_bytes_at": {ps: at_page_size(path, ps) for ps in PAGE_SIZES},
                         "sleep_s": seconds, "reclaim_s": slept.seconds.get("reclaim"),
                         "vision_kept": kept.get(CAMERA),
                         "file_pages": page_bytes(path), "breakdown": file_breakdown(path),
                         "ledger_before_sleep": hot, "ledger_after_sleep": packed,
                         "pack_s": slept.seconds.get("ledger")})
            if storage == "reference" and target:
                rows[-1]["where"], rows[-1]["where_lines"] = breakdown_lines(path, target)
    return rows


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episode", type=Path, default=ROOT / "data" / "c40")
    parser.add_argument("--encoder", type=Path, default=None)
    parser.add_argument("--policy", default="table1-16")
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--encoder-storage", action="append", metavar="HOW",
                        choices=("embed", "float16", "reference"),
                        help="part 3 with only these encoder storages (repeatable)")
    parser.add_argument("--memory-only", action="store_true",
                        help="only part 3 (the memory after sleep), e.g. on a 512 s episode")
    parser.add_argument("--pack", type=Path, action="append", default=[], metavar="LTM",
                        help="only measure packing the ledger of a copy of LTM (repeatable)")
    args = parser.parse_args(argv)
    if args.pack:
        from robolethe.machine import describe

        print(f"machine: {describe()}")
        packs = [pack_copy(p) for p in args.pack]
        for r in packs:
            print_pack(r)
        if args.json is not None:
            args.json.write_text(json.dumps({"machine": describe(), "pack": packs}, indent=2))
        return
    if args.encoder is None and (ROOT / "data" / "enc-c40.model").exists():
        args.encoder = ROOT / "data" / "enc-c40.model"
    from robolethe.machine import describe

    print(f"machine: {describe()}")
    results: dict[str, Any] = {"machine": describe()}
    latent_dim = 64
    if args.encoder is not None:
        from robolethe.encoders.wae import TrainedEncoder

        latent_dim = TrainedEncoder.load(args.encoder).latent_dim
    ltm = args.episode / "raw.ltm"
    if args.memory_only:
        pass
    elif ltm.exists():
        frames = episode_frames(ltm, args.frames)
        results["rendered"] = codec_table(frames, latent_dim)
        print_table(f"rendered {frames[0].shape[1]}x{frames[0].shape[0]} frames "
                    f"({len(frames)} from {ltm})", results["rendered"])
    else:
        print(f"\n(no episode at {args.episode}: rendered frames skipped; "
              "`robolethe simulate --duration 40 -o data/c40` makes one)")
    if args.memory_only:
        pass
    elif glob.glob(VISP):
        frames = visp_frames(args.frames)
        results["visp"] = codec_table(frames, latent_dim)
        print_table(f"ViSP mbt/cube {frames[0].shape[1]}x{frames[0].shape[0]} mono frames "
                    f"({len(frames)})", results["visp"])
    else:
        print("\n(visp-images-data is not installed: real frames skipped; "
              "apt-get install visp-images-data)")
    if args.encoder is not None and ltm.exists() and not args.memory_only:
        results["latent_decisions"] = latent_decisions(ltm, args.encoder)
        print(f"\nEq. 3 with compact latents ({results['latent_decisions']['frames']} frames, "
              "decisions that differ from float32):")
        for key, row in results["latent_decisions"].items():
            if key.startswith("a_min"):
                print(f"  {key}: kept {row['kept_float32']} (float32); float16 kept "
                      f"{row['kept_float16']}, {row['changed_float16']} changed; int8 kept "
                      f"{row['kept_int8']}, {row['changed_int8']} changed")
    if args.encoder is not None and ltm.exists():
        storages = tuple(args.encoder_storage or ("embed", "float16", "reference"))
        results["small_memory"] = (small_memory(args.episode, args.encoder, args.policy,
                                                storages)
                                   + small_memory(args.episode, args.encoder,
                                                  with_tiers(args.policy), storages))
        print(f"\n{args.episode.name} through {args.policy}, then sleep with encoding: stored "
              "data (snapshots + latents + encoder) against the raw bytes of the same kept "
              "snapshots (target <= 1.10); the file adds the ledger and SQLite's pages:")
        for r in results["small_memory"]:
            print(f"  {r['policy']}, encoder {r['encoder_storage']:<9}: "
                  f"data {r['data_bytes'] / 1e6:6.3f} MB "
                  f"(encoder {r['encoder_bytes'] / 1e6:.2f} MB), raw at kept share "
                  f"{r['raw_at_kept_share'] / 1e6:.3f} MB, ratio {r['ratio']:.2f}; file "
                  f"{r['file_bytes'] / 1e6:.2f} MB ({r['file_ratio']:.2f}x); "
                  f"vision kept {100 * (r['vision_kept'] or 0):.1f} %; sleep {r['sleep_s']:.1f} s")
            h, p = r["ledger_before_sleep"], r["ledger_after_sleep"]
            rows = p["hot_rows"] + p["packed_rows"]
            print(f"      ledger: {rows:,} decisions; before sleep {h['hot_rows']:,} hot rows, "
                  f"{per_row(h['hot_bytes'], h['hot_rows'])} bytes/row; after "
                  f"{p['packed_rows']:,} packed, {per_row(p['packed_bytes'], rows)} bytes/row of "
                  f"pages ({p['hot_rows']} hot); packing {r['pack_s'] or 0:.2f} s")
            print(f"      the same file at 4096-byte pages (SQLite's default, before small "
                  f"memories got small pages): {r['file_bytes_at_4096'] / 1e6:.3f} MB "
                  f"({r['file_bytes_at_4096'] / r['raw_at_kept_share']:.2f}x); reclaim "
                  f"{r['reclaim_s'] or 0:.3f} s; at each page size: " + ", ".join(
                      f"{ps}: {n / r['raw_at_kept_share']:.3f}x"
                      for ps, n in r["file_bytes_at"].items()))
            for line in r.pop("where_lines", []):
                print(line)
        by = {(r["policy"], r["encoder_storage"]): r for r in results["small_memory"]}
        plain = by.get((args.policy, "reference"))
        tiered = next((r for (name, st), r in by.items() if st == "reference"
                       and name != args.policy), None)
        if plain and tiered:
            print(f"\n  encoder by reference: file / raw bytes of the kept snapshots "
                  f"{plain['file_ratio']:.2f}x without a tiers step, {tiered['file_ratio']:.2f}x "
                  f"with one (target <= 1.10; at 4096-byte pages "
                  f"{plain['file_bytes_at_4096'] / plain['raw_at_kept_share']:.2f}x and "
                  f"{tiered['file_bytes_at_4096'] / tiered['raw_at_kept_share']:.2f}x)")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main(sys.argv[1:])
