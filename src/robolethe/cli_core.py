"""Core CLI commands: info, query, last-seen, policy, ledger, sleep, check, recover, demo,
tune.

Each command imports the parts of the library it drives, so that building ``robolethe
--help`` needs none of them (nor NumPy).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from robolethe.cli_util import (
    TIME,
    TIME_MAX_NS,
    FiniteFloat,
    OutputPath,
    describe_value,
    fail,
    human_bytes,
)
from robolethe.errors import RoboletheError

if TYPE_CHECKING:
    from robolethe.ids import MemoryID
    from robolethe.offline.sleep import EncoderStorage
    from robolethe.snapshot import Snapshot

#: The longest episode the demos run (the simulator's limit too): a day.
DEMO_MAX_DURATION_S = 24 * 3600.0


class WhenParam(click.ParamType):  # type: ignore[type-arg]
    """A time on an LTM's timeline: absolute (integer ns or a number with a unit, as TIME),
    ``+TIME`` after the LTM's first snapshot, or a wall-clock ISO 8601 date and time
    (``2023-11-14T22:13:23.5Z``; without a UTC offset it is UTC).

    Converts to ``(ns, relative)``; :func:`_resolve` adds the LTM's start to a relative one.
    """

    name = "TIME"

    def convert(self, value: object, param: click.Parameter | None,
                ctx: click.Context | None) -> tuple[int, bool]:
        """``(nanoseconds, relative to the start)``.

        Raises:
            click.BadParameter: not a time, negative, or outside the store's range.
        """
        if isinstance(value, tuple):
            return value
        text = str(value).strip()
        if text.startswith("+"):
            return TIME.convert(text[1:], param, ctx), True
        if "T" in text or (text.count("-") >= 2 and not text.startswith("-")):
            from datetime import UTC, datetime

            try:
                when = datetime.fromisoformat(text)
            except ValueError:
                self.fail(f"{text!r} is not an ISO 8601 date and time (example: "
                          "2023-11-14T22:13:23.5Z)", param, ctx)
            if when.tzinfo is None:
                when = when.replace(tzinfo=UTC)
            epoch = datetime(1970, 1, 1, tzinfo=UTC)
            delta = when - epoch
            ns = (delta.days * 86_400 + delta.seconds) * 1_000_000_000 \
                + delta.microseconds * 1000
            if ns < 0 or ns > TIME_MAX_NS:
                self.fail(f"{text!r} is before 1970 or after the store's last time (2262)",
                          param, ctx)
            return ns, False
        return TIME.convert(text, param, ctx), False


WHEN = WhenParam()
_WHEN_HELP = ("TIME is integer nanoseconds or a number with a unit (12.5s, 300ms, 2min), "
              "+TIME after the LTM's first snapshot (+3s: three seconds into a recording), "
              "or an ISO 8601 wall-clock time (2023-11-14T22:13:23.5Z; UTC without an offset).")


def _start_ns(store: Any) -> int:
    """The time of the LTM's first snapshot (0 for an empty LTM)."""
    firsts = [s.time_ns for e in store.entities()
              if (s := store.at_or_after(e, 0, with_data=False)) is not None]
    return min(firsts, default=0)


def _resolve(when: tuple[int, bool] | None, start: int) -> int | None:
    """A :class:`WhenParam` value as absolute ns (relative ones from ``start``).

    Raises:
        RoboletheError: the time falls after the store's range.
    """
    if when is None:
        return None
    ns, relative = when
    if relative:
        ns += start
        if ns > TIME_MAX_NS:
            raise RoboletheError(f"+{when[0]} ns after the start ({start}) is after the "
                                 "store's last time (2**63 ns)")
    return ns


def _parse_id(text: str, what: str) -> MemoryID:
    """A memory ID from the command line; a snapshot time must fit the store (below 2**63).

    Raises:
        InvalidIDError: malformed, or its time is too large.
    """
    from robolethe.errors import InvalidIDError
    from robolethe.ids import MemoryID

    mid = MemoryID.parse(text)
    if mid.time_ns is not None and mid.time_ns > TIME_MAX_NS:
        raise InvalidIDError(f"{what} {text!r}: a snapshot time must be below 2**63 ns")
    return mid


@click.command("info")
@click.argument("ltm", type=click.Path(dir_okay=False))
@click.option("--policy", "-p", "policy_name",
              help="Also show this policy's budgets over the LTM: each budget, its use and the "
                   "adaptive thresholds in force.")
@click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON.")
def info_cmd(ltm: str, policy_name: str | None, as_json: bool) -> None:
    """Show what an LTM holds: entities, snapshot counts, kept fraction and bytes.

    "offered" counts the snapshots that left working memory for the LTM; "kept" is the share
    of them still stored (after online filters and any offline forgetting).

    With --policy: each budget that applies (the whole memory's, and each rule's over its
    entities), its use (stored bytes against the budget; for a share, against the raw bytes
    estimated from each entity's size sample, every 16th snapshot offered, or without one as
    offered snapshots × mean stored bytes per stored snapshot), and for each
    entity with an adaptive similarity filter (d_min = "auto") the threshold in force: the
    newest similarity decision's threshold in the ledger.
    """
    from robolethe.recall import open_ltm

    budget_view: dict[str, Any] | None = None
    try:
        with open_ltm(ltm) as store:
            infos = [store.info(e) for e in store.entities()]
            size = store.file_size()
            if policy_name is not None:
                budget_view = _budget_view(store, policy_name)
    except RoboletheError as err:
        fail(err)
    if as_json:
        doc: dict[str, Any] = {"path": ltm, "file_bytes": size,
                               "entities": [i.to_json() for i in infos]}
        if budget_view is not None:
            doc.update(budget_view)
        click.echo(json.dumps(doc, indent=2))
        return
    click.echo(f"{ltm}: {len(infos)} entities, {human_bytes(size)} on disk")
    header = f"{'entity':<48} {'stored':>8} {'offered':>8} {'kept':>7} {'bytes':>10}  fields"
    click.echo(header)
    click.echo("-" * len(header))
    for i in infos:
        kept = "-" if i.kept_fraction is None else f"{100 * i.kept_fraction:.2f}%"
        fields = ", ".join(f"{k}: {v.describe()}" for k, v in i.schema.items())
        click.echo(f"{str(i.id):<48} {i.stored:>8} {i.offered:>8} {kept:>7} "
                   f"{human_bytes(i.stored_nbytes):>10}  {fields}")
    _echo_tiers(infos)
    if budget_view is not None:
        _echo_budget_view(budget_view)


def _echo_tiers(infos: list[Any]) -> None:
    """Storage tiers in ``info``: bytes per tier, and each field not stored as recorded."""
    if not any(i.lossy_fields or i.bytes_per_tier.get("latent") for i in infos):
        return
    click.echo("storage tiers (raw = as recorded, lossless; lossy = lossy image codec; "
               "latent = latent vectors, decoded on recall):")
    for i in infos:
        if not (i.lossy_fields or i.bytes_per_tier.get("latent")):
            continue
        per_tier = ", ".join(f"{t} {human_bytes(n)}" for t, n in i.bytes_per_tier.items() if n)
        click.echo(f"  {i.id}: {per_tier}")
        for name in sorted(i.field_tiers):
            counts = ", ".join(f"{n} {t}" for t, n in i.field_tiers[name].items() if n)
            codecs = ", ".join(f"{c} {n}" for c, n in sorted(i.codecs.get(name, {}).items()))
            lossy = " (stored lossy)" if name in i.lossy_fields else ""
            click.echo(f"    {name}{lossy}: {counts}" + (f" [{codecs}]" if codecs else ""))


def _budget_view(store: Any, policy_name: str) -> dict[str, Any]:
    """The ``--policy`` part of ``info``: budgets, their use, adaptive thresholds (JSON-able).

    Raises:
        RoboletheError: the policy does not load.
    """
    import warnings

    from robolethe.filters.adaptive import AdaptiveSimilarityFilter
    from robolethe.offline.evict import budgets
    from robolethe.policy import Policy

    policy = Policy.load(policy_name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # each outcome carries its warning's text
        outcomes = budgets(store, policy, strict=False)
    rows = []
    for o in outcomes:
        b = o.budget
        row: dict[str, Any] = {
            "budget": o.name, "describe": b.describe(),
            "entities": [str(e) for e in o.entities], "stored_bytes": o.bytes_before,
            "target_bytes": o.target_bytes, "share": b.bytes_share,
            "raw_bytes_estimate": o.raw_bytes_estimate,
            "used": (o.bytes_before / o.target_bytes if o.target_bytes else None),
            "stored_share_of_raw": (o.bytes_before / o.raw_bytes_estimate
                                    if o.raw_bytes_estimate else None),
            "raw_estimated_from": _estimated_from(len(o.sampled_raw), len(o.entities)),
            "warning": o.warning}
        if b.has_rate:
            row["rates"] = {"bytes_per_hour": b.bytes_per_hour,
                            "snapshots_per_hour": b.snapshots_per_hour,
                            "per_entity": {str(e): _stored_rate(store, e) for e in o.entities}}
        rows.append(row)
    thresholds = []
    for e in store.entities():
        online = policy.rule_for(e).online
        if not any(isinstance(f, AdaptiveSimilarityFilter) for f in online):
            continue
        found = _newest_threshold(store, e)
        thresholds.append({"entity": str(e), "threshold": found[1] if found else None,
                           "time_ns": found[0] if found else None})
    return {"policy": policy.name, "budgets": rows, "thresholds": thresholds}


def _stored_rate(store: Any, entity: Any) -> dict[str, float | None]:
    """Stored snapshots and bytes per hour of the entity's stored span (``None``: < 2)."""
    times, sizes = store.sizes(entity)
    span_h = (int(times[-1]) - int(times[0])) / 3.6e12 if times.size > 1 else 0.0
    if span_h <= 0:
        return {"snapshots_per_hour": None, "bytes_per_hour": None}
    return {"snapshots_per_hour": times.size / span_h, "bytes_per_hour": int(sizes.sum()) / span_h}


def _newest_threshold(store: Any, entity: Any) -> tuple[int, float | None] | None:
    """(time, threshold) of the entity's newest "similarity" ledger row; ``None``: none.

    "Newest" is the latest snapshot time, and of its rows the last written; the store finds
    it from the newest end (indexed hot rows, then packed chunks from the newest down), not
    by walking a long life's whole ledger.
    """
    row = store.newest_decision(entity, "similarity")
    return None if row is None else (int(row.time_ns), row.threshold)


def _estimated_from(sampled: int, entities: int) -> str:
    """Where a share's raw bytes come from, for ``sampled`` of ``entities`` with a size sample."""
    if not sampled:
        return "stored snapshots"
    return "size sample" if sampled == entities else "size sample and stored snapshots"


def _echo_budget_view(view: dict[str, Any]) -> None:
    click.echo("")
    click.echo(f"budgets of policy {view['policy']}:" if view["budgets"]
               else f"policy {view['policy']} sets no budget")
    for row in view["budgets"]:
        n = len(row["entities"])
        click.echo(f"  {row['budget']} ({n} {'entity' if n == 1 else 'entities'}): "
                   f"{row['describe']}")
        use = f"    stored {human_bytes(row['stored_bytes'])}"
        if row["target_bytes"] is not None:
            use += f" of {human_bytes(row['target_bytes'])} ({100 * row['used']:.1f} % used)"
        if row["raw_bytes_estimate"] is not None:
            share = row["stored_share_of_raw"]
            use += (f"; raw bytes estimated {human_bytes(row['raw_bytes_estimate'])} "
                    f"(from the {row['raw_estimated_from']}), stored = "
                    + ("-" if share is None else f"{100 * share:.3g} %") + " of it")
        click.echo(use)
        for entity, rate in row.get("rates", {}).get("per_entity", {}).items():
            if rate["snapshots_per_hour"] is not None:
                click.echo(f"    {entity}: stored {rate['snapshots_per_hour']:.4g} snapshots, "
                           f"{human_bytes(rate['bytes_per_hour'])} per hour of data")
        if row["warning"]:
            click.echo(f"    warning: {row['warning']}")
    if view["thresholds"]:
        click.echo("adaptive similarity thresholds in force (newest ledger row):")
        for th in view["thresholds"]:
            value = ("- (no similarity decision in the ledger)" if th["time_ns"] is None
                     else f"θ={th['threshold']:.6g} at t={th['time_ns'] / 1e9:.3f} s"
                     if th["threshold"] is not None else "-")
            click.echo(f"  {th['entity']}: {value}")


def _snapshot_json(snap: Snapshot) -> dict[str, Any]:
    import numpy as np

    out: dict[str, Any] = {"id": str(snap.snapshot_id), "time_ns": snap.time_ns,
                           "reconstructed": sorted(snap.reconstructed)}
    if snap.fields is not None:
        out["fidelity"] = {k: snap.fidelity(k) for k in snap.fields}
    if snap.fields is not None:
        out["fields"] = {k: (v.tolist() if isinstance(v, np.ndarray) and v.size <= 64
                             else describe_value(v)) for k, v in snap.fields.items()}
    return out


@click.command("query")
@click.argument("ltm", type=click.Path(dir_okay=False))
@click.argument("entity")
@click.option("--before", "before_", type=WHEN, help="Newest snapshot at or before TIME.")
@click.option("--at", "at_", type=WHEN, help="Snapshot nearest to TIME.")
@click.option("--range", "range_w", type=(WHEN, WHEN),
              help="All snapshots from A to B (inclusive).")
@click.option("--no-data", is_flag=True, help="Times only, without field data.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON lines.")
@click.option("--limit", type=click.IntRange(min=1), default=50, show_default=True,
              help="At most this many snapshots for --range.")
def query_cmd(ltm: str, entity: str, before_: tuple[int, bool] | None,
              at_: tuple[int, bool] | None,
              range_w: tuple[tuple[int, bool], tuple[int, bool]] | None, no_data: bool,
              as_json: bool, limit: int) -> None:
    """Query one entity of an LTM; without an option, its newest snapshot.

    ENTITY is an entity ID such as Vision/ImageRGB/head_camera/rgb, or a snapshot ID
    ENTITY@TIME_NS (as query and ledger print them), which is the same as --at TIME_NS.
    TIME is integer nanoseconds or a number with a unit (12.5s, 300ms, 2min), +TIME after
    the LTM's first snapshot (a bag's times are absolute: +3s is three seconds into the
    recording), or an ISO 8601 wall-clock time (2023-11-14T22:13:23.5Z; UTC without an
    offset).

    \b
    Examples:
      robolethe query robot.ltm Vision/ImageMono/camera/image_raw --at +3s --no-data
      robolethe query robot.ltm RobotState/Localization/tf/base_link_in_map \\
          --range 2023-11-14T22:13:20Z 2023-11-14T22:13:25Z
    """
    from robolethe.recall import open_ltm

    try:
        mid = _parse_id(entity, "ENTITY")
        if any(w is not None and w[1] for w in (before_, at_, *(range_w or ()))):
            with open_ltm(ltm) as store:
                start = _start_ns(store)
        else:
            start = 0
        before, at = _resolve(before_, start), _resolve(at_, start)
        range_ = None if range_w is None else (
            int(_resolve(range_w[0], start)), int(_resolve(range_w[1], start)))  # type: ignore[arg-type]
    except RoboletheError as err:
        fail(err)
    if mid.time_ns is not None:
        if before is not None or at is not None or range_ is not None:
            fail(f"{entity} names a snapshot time (@{mid.time_ns}); give the entity alone "
                 "with --before, --at or --range, or the snapshot ID alone")
        at = mid.time_ns
    if sum(x is not None for x in (before, at, range_)) > 1:
        fail("use at most one of --before, --at, --range")
    if range_ is not None and range_[0] > range_[1]:
        fail(f"--range {range_[0]} {range_[1]}: the start is after the end")
    try:
        eid = mid.entity_id()
        with open_ltm(ltm) as store:
            if not store.has_entity(eid):
                raise RoboletheError(f"{ltm} holds no entity {eid}; it holds: "
                                     + ", ".join(map(str, store.entities())))
            with_data = not no_data
            if range_ is not None:
                snaps = store.range(eid, range_[0], range_[1], with_data=False)
                total = len(snaps)
                snaps = snaps[:limit]
                if with_data:
                    snaps = [store.at_or_before(eid, s.time_ns) for s in snaps]  # type: ignore[misc]
            elif before is not None:
                snaps = [store.at_or_before(eid, before, with_data)]  # type: ignore[list-item]
                total = 1
            elif at is not None:
                b = store.at_or_before(eid, at, False)
                a = store.at_or_after(eid, at, False)
                pick = b if a is None or (b is not None and at - b.time_ns <= a.time_ns - at) else a
                snaps = [store.at_or_before(eid, pick.time_ns, with_data) if pick else None]  # type: ignore[list-item]
                total = 1
            else:
                snaps = [store.latest(eid, with_data)]  # type: ignore[list-item]
                total = 1
    except RoboletheError as err:
        fail(err)
    found = [s for s in snaps if s is not None]
    if not found:
        click.echo("no snapshot matches", err=True)
        sys.exit(1)
    for snap in found:
        if as_json:
            click.echo(json.dumps(_snapshot_json(snap)))
            continue
        rec = "  (reconstruction)" if snap.is_reconstruction else ""
        click.echo(f"{snap.snapshot_id}  t={snap.time_ns / 1e9:.3f} s{rec}")
        for name, value in (snap.fields or {}).items():
            fidelity = snap.fidelity(name)
            note = "" if fidelity == "raw" else f"  [{fidelity}]"
            click.echo(f"    {name}: {describe_value(value)}{note}")
    if range_ is not None and total > len(found):
        click.echo(f"... {total - len(found)} more (raise --limit)", err=True)


@click.command("last-seen")
@click.argument("ltm", type=click.Path(dir_okay=False))
@click.argument("name")
@click.option("--at", "at_", type=WHEN, help="As of TIME (default: the LTM's newest snapshot).")
@click.option("--camera", "cameras", multiple=True, metavar="ENTITY",
              help="Search this camera entity (repeatable; default: every camera whose frames "
                   "carry names).")
@click.option("--field", default="labels", show_default=True,
              help="The text field with the names (a [rule.sightings] table's field).")
@click.option("--pose", metavar="ENTITY", help="The robot-state entity giving where the robot "
              "was (default: the LTM's pose in the map, else its first Localization or "
              "Odometry entity, else base_link in map from the kept TF tree).")
@click.option("--tf", "tf", type=(str, str), metavar="TARGET SOURCE",
              help="Where the robot was from the kept TF tree instead: frame SOURCE in frame "
                   "TARGET at the frame's time (e.g. --tf map base_footprint).")
@click.option("--json", "as_json", is_flag=True, help="Print the answer as JSON.")
def last_seen_cmd(ltm: str, name: str, at_: tuple[int, bool] | None, cameras: tuple[str, ...],
                  field: str, pose: str | None, tf: tuple[str, str] | None,
                  as_json: bool) -> None:
    """Where did the robot last see NAME? The newest kept camera frame whose names (what
    the robot's perception named in it, e.g. ingested from a detections topic through
    [rule.sightings]) include NAME, at or before --at, and where the robot was then.

    Exit status 1: no kept frame names NAME (the names the LTM's frames carry are listed).
    TIME is as for query: integer ns, a number with a unit, +TIME after the LTM's first
    snapshot, or an ISO 8601 UTC time.

    \b
    Example:
      robolethe last-seen robot.ltm cup --at 2025-12-11T05:48:31Z
    """
    from robolethe.recall import last_seen, open_ltm, seen_names

    if pose is not None and tf is not None:
        fail("use one of --pose and --tf")
    try:
        with open_ltm(ltm) as store:
            at = _resolve(at_, _start_ns(store) if at_ is not None and at_[1] else 0)
            ids = [_parse_id(c, "--camera").entity_id() for c in cameras] or None
            pose_id = _parse_id(pose, "--pose").entity_id() if pose is not None else "auto"
            for eid in [*(ids or ()), *([pose_id] if pose is not None else [])]:
                if not store.has_entity(eid):
                    raise RoboletheError(f"{ltm} holds no entity {eid}")
            got = last_seen(store, name, at, cameras=ids, field=field, pose=pose_id, tf=tf)
            known = seen_names(store, at, cameras=ids, field=field) if got is None else {}
    except RoboletheError as err:
        fail(err)
    when = "" if at is None else f" at or before {_when(at)}"
    if got is None:
        names = ", ".join(list(known)[:20]) + (" ..." if len(known) > 20 else "")
        click.echo(f"{name}: no kept frame{when} names it; "
                   + (f"the frames name: {names}" if known else
                      f"no frame{when} carries names in field {field!r}"), err=True)
        sys.exit(1)
    if as_json:
        click.echo(json.dumps(got.to_json()))
        return
    click.echo(f"{name}: last seen in {got.frame.snapshot_id} ({_when(got.time_ns)})")
    click.echo(f"    names: {', '.join(sorted(got.names))}")
    if got.tf is not None and got.position is not None:
        click.echo("    robot: at (" + ", ".join(f"{v:.3f}" for v in got.position) + ") m, "
                   f"TF {got.tf[1]} in {got.tf[0]} at the frame's time")
        return
    if got.pose is None:
        click.echo("    robot: unknown (no robot-state entity or TF tree gives its pose)")
        return
    lag = (got.time_ns - got.pose.time_ns) / 1e9
    at_pose = ("at an unknown place" if got.position is None else
               "at (" + ", ".join(f"{v:.3f}" for v in got.position) + ") m")
    click.echo(f"    robot: {at_pose}, {got.pose.snapshot_id} ("
               + (f"{lag:.3f} s before the frame)" if lag >= 0 else
                  f"{-lag:.3f} s after the frame: no older pose is kept)"))


def _when(t: int) -> str:
    """A snapshot time for people: UTC for epoch times (a real recording's), else seconds."""
    if t < 10**17:  # before 1973: a recording's own clock (a simulated episode's, from 0)
        return f"t = {t / 1e9:.3f} s"
    from datetime import UTC, datetime

    stamp = datetime.fromtimestamp(t // 1_000_000_000, UTC).strftime("%Y-%m-%d %H:%M:%S")
    return f"{stamp}.{t % 1_000_000_000:09d} UTC"


@click.group("policy")
def policy_group() -> None:
    """List and show forgetting policies (presets and TOML files)."""


@policy_group.command("list")
def policy_list_cmd() -> None:
    """List the shipped presets with a one-line description each."""
    from robolethe.policies import preset_description, preset_names

    names = preset_names()
    width = max(11, *map(len, names))
    for name in names:
        click.echo(f"{name:<{width}} {preset_description(name)}")


@policy_group.command("show")
@click.argument("name")
def policy_show_cmd(name: str) -> None:
    """Show a preset or policy file: what it does per entity, then its TOML."""
    from robolethe.policy import Policy

    try:
        policy = Policy.load(name)
    except RoboletheError as err:
        fail(err)
    click.echo(f"# {policy.name}: {policy.description}")
    for line in policy.describe().splitlines():
        click.echo(f"#   {line}")
    for line in _budget_words(policy):
        click.echo(f"#   {line}")
    click.echo(policy.text.rstrip())


#: How ``sleep`` meets a budget, in words (``policy show`` of a policy with budgets).
_SLEEP_WORDS = (
    "sleep: evicts the least valuable snapshots (redundancy with kept neighbours, weighted by "
    "age and use, per byte saved) until every byte budget is met; never the newest of an "
    "entity, its protect_recent stretch or below a floor")
_SHARE_WORDS = (
    "a share is of the raw bytes: what policy none would store, estimated from a size sample "
    "(every 16th snapshot offered, kept or not, encoded) or, without one, as offered "
    "snapshots × mean stored bytes per stored snapshot")
_LAST_SEEN_WORDS = (
    "last_seen: a camera frame's value is instead the seconds of \"where did I last see "
    "this?\" (its colour words, or its sightings names) whose answer would move farther "
    "than the place size without it; in a rule's budget, the pose at each kept frame is kept "
    "with it")
_AUTO_WORDS = (
    "d_min=auto: Eq. 1's threshold moves so the kept share (or rate) online follows the "
    "budget; sleep then makes the bytes exact")


def _budget_words(policy: Any) -> list[str]:
    """What a policy's budgets do, in words (nothing for a policy without budgets)."""
    from robolethe.filters.adaptive import AdaptiveSimilarityFilter

    if not policy.has_budget:
        return []
    budgets = [policy.budget, *(r.budget for r in policy.rules)]
    lines = [_SLEEP_WORDS]
    if any(b is not None and b.bytes_share is not None for b in budgets):
        lines.append(_SHARE_WORDS)
    if any(b is not None and b.last_seen_m is not None for b in budgets):
        lines.append(_LAST_SEEN_WORDS)
    if any(isinstance(f, AdaptiveSimilarityFilter) for r in policy.rules for f in r.online):
        lines.append(_AUTO_WORDS)
    return lines


@click.command("ledger")
@click.argument("ltm", type=click.Path(dir_okay=False))
@click.option("--entity", metavar="ID",
              help="Only this entity, or every entity under a prefix (Vision, "
                   "Vision/ImageRGB, ...).")
@click.option("--at", "at_", type=WHEN, help="Only decisions about the snapshot at TIME.")
@click.option("--forgotten", is_flag=True, help="Only decisions that forgot a snapshot.")
@click.option("--limit", type=click.IntRange(min=1), default=50, show_default=True,
              help="At most this many decisions; a cut is said on stderr, with the total.")
def ledger_cmd(ltm: str, entity: str | None, at_: tuple[int, bool] | None, forgotten: bool,
               limit: int) -> None:
    """Why is it gone? Print forgetting decisions from an LTM's ledger.

    --entity takes an entity, a prefix of entities (as export --entity does), or a snapshot
    ID ENTITY@TIME_NS, the same as --entity ENTITY --at TIME_NS. TIME as for query: ns or a
    number with a unit, +TIME after the first snapshot, or ISO 8601.

    \b
    Examples:
      robolethe ledger robot.ltm --entity Vision --forgotten --limit 1000
      robolethe ledger robot.ltm --entity Vision/ImageRGB/head_camera/rgb --at +12.5s
    """
    from robolethe.recall import open_ltm

    mid = None
    try:
        if entity is not None:
            mid = _parse_id(entity, "--entity")
    except RoboletheError as err:
        fail(err)
    if mid is not None and mid.time_ns is not None:
        if mid.entity is None:
            fail(f"--entity {entity}: a snapshot time needs a whole entity ID "
                 "(Memory/Core/Provider/entity@TIME)")
        if at_ is not None and at_ != (mid.time_ns, False):
            fail(f"--entity {entity} names the time {mid.time_ns}, --at another")
        at_, mid = (mid.time_ns, False), mid.entity_id()
    shown = more = 0
    try:
        with open_ltm(ltm) as store:
            at = _resolve(at_, _start_ns(store) if at_ is not None and at_[1] else 0)
            rows = store.ledger()
            under = None
            if mid is not None and mid.entity is not None:
                rows = store.ledger(mid, at)  # one snapshot's rows through the indexes
            elif mid is not None:
                under = {e for e in store.entities() if mid.contains(e)}
                if not under:
                    raise RoboletheError(f"{ltm} holds no entity under {entity}; it holds: "
                                         + ", ".join(map(str, store.entities())))
            for row in rows:
                if (at is not None and row.time_ns != at) or (forgotten and row.kept) \
                        or (under is not None and row.entity not in under):
                    continue
                if shown >= limit:
                    more += 1
                    continue
                score = "-" if row.score is None else f"{row.score:.6g}"
                thr = "-" if row.threshold is None else f"{row.threshold:g}"
                click.echo(f"{row.entity}@{row.time_ns}  {row.mechanism:<12} score={score:<12} "
                           f"threshold={thr:<8} {'kept' if row.kept else 'FORGOTTEN'}"
                           + (f"  {row.detail}" if row.detail else ""))
                shown += 1
    except RoboletheError as err:
        fail(err)
    if more:
        click.echo(f"... showed {shown} of {shown + more} decisions (raise --limit to see "
                   "more)", err=True)
    elif not shown:
        click.echo("no decision matches", err=True)


@click.command("demo")
@click.option("-o", "--out", type=OutputPath(file_okay=False, suffix_room=64),
              default="reports/demo",
              show_default=True, help="Folder for the episode, the memory and the report.")
@click.option("--policy", default=None,
              help="The policy shown beside the budget (preset or TOML file) [default: "
                   "table1-16, the paper's row; with --synthetic table1-6, since the "
                   "generated stream has no episode to sleep on].")
@click.option("--duration", type=FiniteFloat(0, DEMO_MAX_DURATION_S, min_open=True),
              default=None, help="Seconds of episode (default 40; 30 with --synthetic).")
@click.option("--synthetic", is_flag=True,
              help="Only show online forgetting on a generated stream (seconds, no simulator).")
def demo_cmd(out: str, policy: str | None, duration: float | None, synthetic: bool) -> None:
    """The main job in small: a simulated episode, forgetting on a budget, and the score.

    Renders a short household episode (reused on reruns) and records it twice: through a
    budget (the memory may hold 2 % of the recording's bytes; it forgets by value at a sleep
    every 2 s) and through the paper's row --policy (default table1-16; a small Deep
    Episodic Memory autoencoder is trained for its latent filter). Every 2 s of the episode
    the robot is asked where it last saw each object, from what its memory holds then;
    uniform subsampling and reservoir sampling at the same bytes are asked the same.
    Writes OUT/report.md (the comparison, in words), OUT/budget/ and OUT/POLICY/ (the
    evaluation reports with plots).
    """
    from robolethe.extras import require
    from robolethe.policy import Policy

    if policy is None:
        policy = "table1-6" if synthetic else "table1-16"  # no episode to sleep on
    try:
        pol = Policy.load(policy)  # a bad policy fails now, not after the episode is rendered
        # the extras too: matplotlib for the plots; pybullet and the encoder for an episode
        require(["plots"] if synthetic else ["sim", *pol.extras],
                "robolethe demo --synthetic" if synthetic else "robolethe demo")
        if synthetic:
            from robolethe.demo.online import run_online_demo

            run_online_demo(Path(out), policy, 30.0 if duration is None else duration)
        else:
            from robolethe.demo.household import run_household_demo

            run_household_demo(Path(out), policy, 40.0 if duration is None else duration)
    except RoboletheError as err:
        fail(err)


@click.command("sleep")
@click.argument("ltms", metavar="LTM...", nargs=-1, required=True,
                type=click.Path(dir_okay=False, exists=True))
@click.option("--policy", "-p", required=True, help="Preset name or policy TOML file.")
@click.option("--encoder", "encoders", type=click.Path(dir_okay=False, exists=True),
              multiple=True, metavar="MODEL",
              help="Trained encoder (from `train-encoder`) for policies that encode images; "
                   "stored in the LTM. Give one per image kind for several cameras (colour, "
                   "grey, depth): each entity is encoded by the one trained on its kind. "
                   "Default: the newest stored encoder of the entity's kind.")
@click.option("--encoder-storage", type=click.Choice(["embed", "float16", "reference"]),
              default="embed", show_default=True,
              help="How --encoder goes into the LTM: its weights; its weights as float16 (half "
                   "the bytes); or only its hash and path (a model file many LTMs share, "
                   "verified on load: keep it where it is).")
@click.option("--now", "now", type=TIME,
              help="'Now' for age-mode decay (default: the newest snapshot time in the LTM).")
@click.option("--no-reclaim", is_flag=True, help="Skip the final VACUUM (faster, file keeps size).")
@click.option("--ray", "ray_address", metavar="ADDRESS",
              help="Sleep the LTMs as Ray tasks (fleet extra): local (a Ray instance for this "
                   "run), auto, HOST:PORT or ray://HOST:PORT. Results are those of a local run.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON (a list for "
                                                       "several LTMs).")
@click.option("--quiet", "-q", is_flag=True, help="No progress bars.")
def sleep_cmd(ltms: tuple[str, ...], policy: str, encoders: tuple[str, ...],
              encoder_storage: EncoderStorage,
              now: int | None, no_reclaim: bool, ray_address: str | None, as_json: bool,
              quiet: bool) -> None:
    """Offline forgetting while the robot is idle: decay, encoding, latent filter, tiers.

    Forgotten snapshots are deleted for good (each step per entity in one transaction, with
    its ledger rows) and the file is vacuumed, so what was forgotten leaves it (an encoder
    stored with --encoder adds its weights: a small LTM can grow). A second sleep judges only
    what arrived since the last one. A policy's [rule.offline.tiers] keeps older images
    lossy or as latents only (ledger mechanism "tier"), e.g.
    `robolethe sleep robot.ltm --policy tiers-lossy`. Several LTMs are slept one after the
    other, or as Ray tasks with --ray (e.g. `robolethe sleep robots/*.ltm -p table1-16 --ray
    local`).
    """
    import warnings

    from robolethe.offline.sleep import sleep
    from robolethe.policy import PolicyWarning

    encoder: str | list[str] | None = (encoders[0] if len(encoders) == 1
                                       else list(encoders) if encoders else None)
    if len(encoders) > 1 and ray_address is not None:
        fail("several --encoder are not available with --ray")
    if len(ltms) > 1:
        from robolethe.recall import open_ltm

        try:  # every file is an LTM before the first is changed
            for path in ltms:
                with open_ltm(path):
                    pass
        except RoboletheError as err:
            fail(err)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PolicyWarning)
        try:
            if encoder_storage != "embed" and ray_address is not None:
                fail(f"--encoder-storage {encoder_storage} is not available with --ray")
            if encoder_storage != "embed":  # one after the other, here
                reports = [sleep(p, policy, encoder=encoder, now_ns=now, reclaim=not no_reclaim,
                                 progress=not quiet, encoder_storage=encoder_storage)
                           for p in ltms]
            elif len(encoders) > 1:  # one after the other, here
                reports = [sleep(p, policy, encoder=encoder, now_ns=now, reclaim=not no_reclaim,
                                 progress=not quiet) for p in ltms]
            elif len(ltms) > 1 or ray_address is not None:
                from robolethe.fleet.compute import sleep_many

                reports = sleep_many(ltms, policy, encoder=encoders[0] if encoders else None,
                                     now_ns=now,
                                     reclaim=not no_reclaim, progress=not quiet,
                                     ray_address=ray_address)
            else:
                reports = [sleep(ltms[0], policy, encoder=encoder, now_ns=now,
                                 reclaim=not no_reclaim, progress=not quiet)]
        except RoboletheError as err:
            fail(err)
    for w in caught:
        if issubclass(w.category, PolicyWarning):
            click.echo(f"warning: {w.message}", err=True)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if as_json:
        docs = [r.to_json() for r in reports]
        click.echo(json.dumps(docs[0] if len(ltms) == 1 else docs, indent=2))
        return
    for ltm, report in zip(ltms, reports, strict=True):
        _print_sleep(ltm, report)


def _print_sleep(ltm: str, report: Any) -> None:
    click.echo(f"{ltm}: policy {report.policy}"
               + (f", encoder {report.encoder_hash[:12]}" if report.encoder_hash else ""))
    click.echo(f"{'entity':<48} {'before':>8} {'after':>8} {'decay':>7} {'latent':>7} "
               f"{'encoded':>8} {'raw dropped':>11}")
    for e in report.entities:
        click.echo(f"{str(e.id):<48} {e.before:>8} {e.after:>8} {e.forgotten.get('decay', 0):>7} "
                   f"{e.forgotten.get('latent', 0):>7} {e.encoded:>8} {e.raw_dropped:>11}")
    for e in report.entities:
        if any(e.tiers.values()):
            click.echo(f"tiers {e.id}: {e.tiers.get('lossy', 0)} lossy, "
                       f"{e.tiers.get('latent', 0)} latent only, {e.tiers.get('recoded', 0)} "
                       f"recoded lossless; {human_bytes(e.tier_bytes_saved)} saved")
    if report.budget:
        from robolethe.units import format_size  # budgets speak decimal units, as policies

    for b in report.budget:
        target = "no byte target" if b.target_bytes is None else format_size(b.target_bytes)
        click.echo(f"budget {b.name}: stored {format_size(b.bytes_before)} -> "
                   f"{format_size(b.bytes_after)} of {target}; evicted {b.evicted} snapshots "
                   f"({format_size(b.bytes_evicted)})"
                   + ("" if b.warning is None else f"; {b.warning}"))
    for eid, n in sorted(report.covered.items()):
        click.echo(f"coverage {eid}: kept {n} snapshot{'s' if n != 1 else ''} the value "
                   "alone would have evicted (the last of "
                   f"{'their stretches' if n != 1 else 'its stretch'} of the past)")
    steps = ", ".join(f"{k} {v:.2f} s" for k, v in report.seconds.items() if v)
    click.echo(f"file {human_bytes(report.bytes_before)} -> {human_bytes(report.bytes_after)}; "
               f"{report.total_seconds:.2f} s ({steps or 'nothing to do'})")


@click.command("check")
@click.argument("ltm", type=click.Path(dir_okay=False))
@click.option("--deep", is_flag=True, help="Also decode every stored blob (slower).")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def check_cmd(ltm: str, deep: bool, as_json: bool) -> None:
    """Check an LTM's integrity and consistency; changes nothing.

    A damaged file (SQLite finds pages malformed, or stored values do not read back) is
    reported with what is still readable of it, per entity, and the command that copies
    that into a new LTM (`robolethe recover LTM -o NEW`).

    Exit code 0: healthy; 1: problems found (listed); 2: not an LTM or cannot be opened.
    """
    from robolethe.store.check import check_ltm

    try:
        report = check_ltm(ltm, deep=deep)
    except RoboletheError as err:
        fail(err)
    if as_json:
        click.echo(json.dumps(report.to_json(), indent=2))
    else:
        for item in report.checked:
            click.echo(f"checked: {item}")
        if report.stats:
            click.echo(", ".join(f"{k} {v}" for k, v in report.stats.items()))
        for problem in report.problems:
            click.echo(f"PROBLEM: {problem}")
        for line in report.readable:
            click.echo(f"readable: {line}")
        if report.salvage:
            click.echo(f"to salvage it: {report.salvage}")
        click.echo(f"{ltm}: {'healthy' if report.ok else f'{len(report.problems)} problem(s)'}"
                   + (" (damaged)" if report.damaged else ""))
    sys.exit(0 if report.ok else 1)


@click.command("recover")
@click.argument("damaged", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=OutputPath(dir_okay=False, suffix_room=8),
              help="The new LTM to write (never DAMAGED itself).")
@click.option("--overwrite", is_flag=True, help="Replace an existing OUTPUT.")
@click.option("--json", "as_json", is_flag=True, help="Print what was recovered as JSON.")
def recover_cmd(damaged: str, output: str, overwrite: bool, as_json: bool) -> None:
    """Copy what is still readable of a damaged LTM into a new, healthy LTM.

    Reads DAMAGED table by table around its damaged pages (as `ros2 bag reindex` and
    SQLite's .recover salvage what they can) and copies every snapshot that is whole (each
    field's blob decodes; a field kept only as a latent with its encoder), the entity
    contracts and counters, the ledger (hot rows and every packed chunk that decodes),
    encoders, latents, uses, sleep marks and metadata, unchanged, into OUTPUT. Lost
    snapshots count as forgotten offline, so OUTPUT passes `robolethe check`. DAMAGED is only
    read; OUTPUT appears only when it is complete. Prints per entity what was recovered and
    lost.

    Exit status 0: OUTPUT written and healthy; 1: written, but check finds problems in it
    (listed); 2: nothing written (DAMAGED is not an LTM, nothing of it is readable, or
    OUTPUT cannot be written).

    Example:
      robolethe check robot.ltm || robolethe recover robot.ltm -o saved.ltm
    """
    from robolethe.store.recover import recover_ltm

    try:
        salvage = recover_ltm(damaged, output, overwrite=overwrite)
    except RoboletheError as err:
        fail(err)
    if as_json:
        click.echo(json.dumps(salvage.to_json(), indent=2))
    else:
        lost = salvage.lost_snapshots
        click.echo(f"recovered {damaged} -> {output}: {salvage.snapshots} snapshots"
                   + (f" ({lost} lost)" if lost else "")
                   + f", {salvage.ledger_rows} ledger decisions")
        for line in salvage.lines(verb="recovered"):
            click.echo(f"  {line}")
        for problem in salvage.output_problems:
            click.echo(f"PROBLEM: {problem}")
        click.echo(f"{output}: " + ("healthy" if not salvage.output_problems else
                                    f"{len(salvage.output_problems)} problem(s) remain"))
    sys.exit(1 if salvage.output_problems else 0)


@click.command("tune")
@click.argument("recordings", nargs=-1, required=True, type=click.Path())
@click.option("--budget", "-b", required=True,
              help='Stored bytes for the recordings together ("2 GB", "500 MiB") or a share '
                   'of their raw bytes ("1%").')
@click.option("-o", "--output", required=True, type=OutputPath(dir_okay=False, suffix_room=8),
              help="The policy TOML to write.")
@click.option("--name", default="tuned", show_default=True, help="The policy's name.")
@click.option("--n", "n", type=click.IntRange(1, 64), default=2, show_default=True,
              help="Eq. 1's reference count: compare against the last N kept snapshots.")
@click.option("--overwrite", is_flag=True, help="Replace an existing OUTPUT.")
@click.option("--json", "as_json", is_flag=True, help="Print the prediction as JSON.")
def tune_cmd(recordings: tuple[str, ...], budget: str, output: str, name: str, n: int,
             overwrite: bool, as_json: bool) -> None:
    """Derive a static policy that meets a storage budget from past recordings.

    RECORDING is an LTM recorded with policy none, a simulator episode folder holding
    raw.ltm, or a ROS bag (.bag, .mcap, .db3 or a ROS 2 bag folder; read with policy none
    and the default topic map, as robolethe ingest does). Each entity is given the same share
    of its raw bytes; its Eq. 1 threshold (d_min of the similarity filter) is the quantile
    of its novelties, replayed through the filter a few times, that keeps that share. Prints
    the kept share and bytes predicted per entity and writes a commented TOML to edit and
    use (--policy FILE).
    """
    import os
    import tempfile
    import warnings

    from robolethe.judge.tune import TuneWarning, tune, write_policy
    from robolethe.policy import Policy

    out = Path(output)
    if out.exists() and not overwrite:
        fail(f"{output} exists; give --overwrite to replace it")
    if out.exists() and not out.is_file():
        fail(f"{output} is not a file")
    if not name.strip() or any(not c.isprintable() for c in name):
        fail(f"--name {name!r}: give a printable, non-empty name")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", TuneWarning)
            result = tune(recordings, budget, n=n)
        text = write_policy(result, name)
        Policy.from_toml(text, origin=output)  # what is written loads
    except RoboletheError as err:
        fail(err)
    for w in caught:
        click.echo(f"warning: {w.message}", err=True)
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        fail(f"{output}: the folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=".tune-", suffix=".toml", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if as_json:
        click.echo(json.dumps({**result.to_json(), "output": output}, indent=2))
        return
    click.echo(f"budget {budget} = {human_bytes(result.budget_bytes)} of "
               f"{human_bytes(result.raw_bytes)} raw ({len(result.recordings)} recording(s))")
    header = (f"{'entity':<48} {'d_min':>11} {'kept':>12} {'share':>8} {'bytes':>10} "
              f"{'of budget':>9}")
    click.echo(header)
    click.echo("-" * len(header))
    for e in result.entities:
        d_min = "-" if e.d_min is None else f"{e.d_min:.5g}"
        of = 100 * e.kept_bytes / e.budget_bytes if e.budget_bytes else 0.0
        click.echo(f"{str(e.entity):<48} {d_min:>11} {f'{e.kept}/{e.snapshots}':>12} "
                   f"{100 * e.kept_share:>7.3g}% {human_bytes(e.kept_bytes):>10} {of:>8.1f}%")
    click.echo(f"predicted {human_bytes(result.kept_bytes)} "
               f"({100 * result.kept_bytes / result.budget_bytes:.1f} % of the budget); "
               f"wrote {output}")


COMMANDS = [info_cmd, query_cmd, last_seen_cmd, policy_group, ledger_cmd, sleep_cmd, check_cmd,
            recover_cmd, demo_cmd, tune_cmd]
