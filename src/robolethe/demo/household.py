"""``make demo``: the main job in small.

A short simulated household episode goes through policy ``table1-16`` (online frequency and
MSE similarity while recording, then ``sleep``: decay, Deep Episodic Memory encoding and the
latent filter), and the robot answers "where did I last see each object?" from what it kept,
scored against the same episode with no forgetting.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path

import click
import numpy as np
from tqdm import tqdm

from robolethe import Policy, open_ltm
from robolethe.eval.detector import ColourPairDetector
from robolethe.eval.experiment import Episode, load_episode, replay_stream
from robolethe.eval.localization import VISION_ID, Sighting, last_seen, score
from robolethe.sim.layout import is_episode
from robolethe.sleep import sleep

__all__ = ["run_household_demo"]


def run_household_demo(out: Path, policy_name: str = "table1-16", duration_s: float = 40.0,
                       seed: int = 1, encoder_steps: int = 120) -> Path:
    """Run the demo into ``out``; returns the report's path. Reuses episode and encoder.

    Raises:
        RoboletheError: the policy is unknown, or simulating or sleeping failed.
    """
    from robolethe.encoders.episodes import train_on_episodes
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig
    from robolethe.sim import iter_episode, simulate

    out.mkdir(parents=True, exist_ok=True)
    policy = Policy.load(policy_name)
    episode_dir = out / "episode"
    meta_ok = is_episode(episode_dir)
    if meta_ok and abs(load_episode(episode_dir).duration_s - duration_s) > 1e-6:
        meta_ok = False
    t0 = time.perf_counter()
    if not meta_ok:
        click.echo(f"1/5 simulating a {duration_s:g} s household episode (seed {seed}) ...")
        simulate(duration_s, seed, 40, episode_dir, progress=True, force=True)
    else:
        click.echo(f"1/5 reusing the episode in {episode_dir}")
    sim_s = time.perf_counter() - t0
    ep = load_episode(episode_dir)

    encoder_path = out / "encoder.model"
    t0 = time.perf_counter()
    if encoder_path.exists():
        click.echo(f"2/5 reusing the encoder {encoder_path}")
        model = TrainedEncoder.load(encoder_path)
    else:
        click.echo(f"2/5 training the Deep Episodic Memory autoencoder ({encoder_steps} steps) ...")
        model = train_on_episodes([episode_dir], WAEConfig(steps=encoder_steps, max_frames=1200),
                                  progress=True)
        model.save(encoder_path)
    train_s = time.perf_counter() - t0

    click.echo(f"3/5 recording the episode through policy {policy.name} ...")
    ltm = out / "memory.ltm"
    stream = list(iter_episode(episode_dir, with_data=True))
    t0 = time.perf_counter()
    online_s = replay_stream(tqdm(stream, desc="record", unit="snap", leave=False), ltm, policy)
    record_s = time.perf_counter() - t0
    del stream
    with open_ltm(ltm) as store:
        after_online = {str(e): store.count(e) for e in store.entities()}

    click.echo("4/5 sleeping: decay, encoding, latent filter ...")
    report = sleep(ltm, policy, encoder=model, progress=True)

    click.echo("5/5 where did I last see each object?")
    detector = ColourPairDetector(ep.models)
    names = [m.name for m in ep.models]
    with open_ltm(ep.raw_ltm) as raw:
        reference = last_seen(raw, detector, names)
    with open_ltm(ltm) as store:
        answers = last_seen(store, detector, names)
        # Why is the frame of each last sighting gone? Ask the ledger.
        why: dict[int, str] = {}
        decay_cut: int | None = None
        for row in store.ledger(VISION_ID):
            if not row.kept:
                why[row.time_ns] = row.mechanism
                if row.mechanism == "decay":
                    decay_cut = row.time_ns if decay_cut is None else max(decay_cut, row.time_ns)
        kept = {str(e): store.count(e) for e in store.entities()}
        kept_bytes = {str(e): store.info(e).stored_nbytes for e in store.entities()}
        kept_times = {str(e): store.times(e) for e in store.entities()}
    result = score(answers, reference)

    lines = [f"# robolethe demo: policy {policy.name}", "",
             f"{policy.description}", "",
             f"Episode: {ep.duration_s:g} s simulated household (seed {seed}), "
             f"{len(ep.models)} objects; head camera 30 Hz, robot state 100 Hz.", "",
             "| entity | recorded | after online | after sleep | kept | bytes recorded "
             "| bytes kept |",
             "|---|---|---|---|---|---|---|"]
    total_raw = total_kept = 0
    for eid, n_raw in sorted((str(k), v) for k, v in ep.raw_counts.items()):
        k = kept.get(eid, 0)
        total_raw += n_raw
        total_kept += k
        raw_b = ep.raw_bytes[next(e for e in ep.raw_bytes if str(e) == eid)]
        lines.append(f"| {eid} | {n_raw} | {after_online.get(eid, 0)} | {k} | "
                     f"{100 * k / n_raw:.2f} % | {raw_b / 1e6:.2f} MB | "
                     f"{kept_bytes.get(eid, 0) / 1e6:.3f} MB |")
    lines += [f"| **total** | {total_raw} | {sum(after_online.values())} | {total_kept} | "
              f"**{100 * total_kept / total_raw:.2f} %** | | |", "",
              f"Online filters: {online_s:.2f} s ({100 * online_s / ep.duration_s:.2f} % of the "
              f"episode); sleep: {report.total_seconds:.1f} s "
              f"({100 * report.total_seconds / ep.duration_s:.1f} % of the episode); file "
              f"{report.bytes_before / 1e6:.1f} MB -> {report.bytes_after / 1e6:.1f} MB.", "",
              f"**Localization: {result.correct} correct, {result.incorrect} incorrect, "
              f"{result.not_found} not found** of the {result.total} objects the robot saw "
              f"(tolerance 0.5 m; {len(result.unseen_in_reference)} never in view).", "",
              "| object | last seen (no forgetting) | last seen (kept memory) | error | verdict | "
              "why that frame is gone |",
              "|---|---|---|---|---|---|"]
    for name in names:
        ref, got = reference.get(name), answers.get(name)
        if ref is None:
            continue
        err = result.errors_m.get(name)
        gone = why.get(ref.time_ns, "-") if got is None or got.time_ns != ref.time_ns else "-"
        lines.append(f"| {name} | {_where(ref)} | {'-' if got is None else _where(got)} | "
                     f"{'-' if err is None else f'{err:.2f} m'} | {result.per_object[name]} | "
                     f"{gone} |")
    missed = [n for n in names if reference.get(n) is not None
              and result.per_object.get(n) != "correct"]
    if missed:
        last_sighting = {n: s.time_ns for n in missed if (s := reference[n]) is not None}
        early = [n for n, t in last_sighting.items() if decay_cut is not None and t <= decay_cut]
        last_frame: dict[str, int] = {}
        for t in last_sighting.values():
            key = why.get(t, "kept")
            last_frame[key] = last_frame.get(key, 0) + 1
        lines += ["", f"Why {len(missed)} objects were not answered correctly: {len(early)} were "
                  "last seen (without forgetting) in the older part of the episode that "
                  "normalised decay forgets (a_min = 1.679: the first 51.8 %), so every frame "
                  "showing them is gone for good — the paper's mechanism taken at its word. "
                  "The frame of each one's last sighting was forgotten by: "
                  + ", ".join(f"{k} {v}" for k, v in sorted(last_frame.items()))
                  + " (`robolethe ledger`). `robolethe experiment` measures which settings keep "
                  "every answer."]
    lines += ["", "![what was kept](kept_timeline.png)", "",
              f"Times on this machine: simulate {sim_s:.0f} s, train encoder {train_s:.0f} s, "
              f"record {record_s:.1f} s, sleep {report.total_seconds:.1f} s."]
    _plot_kept(kept_times, ep, reference, out / "kept_timeline.png")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")

    click.echo("")
    for line in lines[6:len(lines) - 3]:
        if line.startswith("|---"):
            continue
        click.echo(line.replace("**", ""))
    click.echo(f"\nreport: {path}")
    return path


def _where(sighting: Sighting) -> str:
    where = sighting.position
    at = "" if where is None else f" at ({where[0]:.2f}, {where[1]:.2f})"
    return f"{sighting.time_ns / 1e9:.2f} s{at}"


def _plot_kept(kept_times: Mapping[str, np.ndarray], ep: Episode,
               reference: Mapping[str, Sighting | None], path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 3.2))
    ax = fig.subplots()
    entities = sorted(kept_times)
    for i, eid in enumerate(entities):
        t = kept_times[eid] / 1e9
        ax.scatter(t, np.full(t.size, i), marker="|", s=120, color="tab:blue")
    for ref in reference.values():
        if ref is not None:
            ax.axvline(ref.time_ns / 1e9, color="lightgrey", lw=0.6, zorder=0)
    ax.set_yticks(range(len(entities)), [e.split("/")[-1] for e in entities])
    ax.set_xlim(0, ep.duration_s)
    ax.set_xlabel("episode time (s); grey: an object's last sighting without forgetting")
    ax.set_title("kept snapshots per entity")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
