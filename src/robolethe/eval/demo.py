"""``make demo``: the main job in small.

A short simulated household episode goes through policy ``table1-16`` (online frequency and
MSE similarity while recording, then ``sleep``: decay, Deep Episodic Memory encoding and the
latent filter), and the robot answers "where did I last see each object?" from what it kept,
scored against the same episode with no forgetting.
"""

from __future__ import annotations

import time
from pathlib import Path

import click
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from robolethe.eval.detector import ColourPairDetector  # noqa: E402
from robolethe.eval.experiment import load_episode, replay_stream  # noqa: E402
from robolethe.eval.localization import VISION_ID, last_seen, score  # noqa: E402
from robolethe.policy import Policy  # noqa: E402
from robolethe.sleep import sleep  # noqa: E402
from robolethe.store import open_ltm  # noqa: E402


def run_main_demo(out: Path, policy_name: str = "table1-16", duration_s: float = 40.0,
                  seed: int = 1, encoder_steps: int = 120) -> Path:
    """Run the demo into ``out``; returns the report's path. Reuses episode and encoder."""
    from robolethe.encoders.episodes import train_on_episodes
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig
    from robolethe.sim import iter_episode, simulate

    out.mkdir(parents=True, exist_ok=True)
    policy = Policy.load(policy_name)
    episode_dir = out / "episode"
    meta_ok = (episode_dir / "raw.ltm").exists() and (episode_dir / "episode.json").exists()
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
        why = {}
        decay_cut = None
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
             "| entity | recorded | after online | after sleep | kept | bytes recorded | bytes kept |",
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
        g = "-" if got is None else f"{got.time_ns / 1e9:.2f} s at ({got.position[0]:.2f}, {got.position[1]:.2f})"
        err = result.errors_m.get(name)
        gone = why.get(ref.time_ns, "-") if got is None or got.time_ns != ref.time_ns else "-"
        lines.append(f"| {name} | {ref.time_ns / 1e9:.2f} s at ({ref.position[0]:.2f}, "
                     f"{ref.position[1]:.2f}) | {g} | {'-' if err is None else f'{err:.2f} m'} | "
                     f"{result.per_object[name]} | {gone} |")
    missed = [n for n in names if reference.get(n) is not None
              and result.per_object.get(n) != "correct"]
    if missed:
        early = [n for n in missed if decay_cut is not None and reference[n].time_ns <= decay_cut]
        last_frame = {}
        for n in missed:
            key = why.get(reference[n].time_ns, "kept")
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
    _plot_kept(kept_times, ep, reference, answers, out / "kept_timeline.png")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")

    click.echo("")
    for line in lines[6:len(lines) - 3]:
        if line.startswith("|---"):
            continue
        click.echo(line.replace("**", ""))
    click.echo(f"\nreport: {path}")
    return path


def _plot_kept(kept_times: dict[str, np.ndarray], ep, reference, answers, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(10, 3.2))
    entities = sorted(kept_times)
    for i, eid in enumerate(entities):
        t = kept_times[eid] / 1e9
        ax.scatter(t, np.full(t.size, i), marker="|", s=120, color="tab:blue")
    for name, ref in reference.items():
        if ref is not None:
            ax.axvline(ref.time_ns / 1e9, color="lightgrey", lw=0.6, zorder=0)
    ax.set_yticks(range(len(entities)), [e.split("/")[-1] for e in entities])
    ax.set_xlim(0, ep.duration_s)
    ax.set_xlabel("episode time (s); grey: an object's last sighting without forgetting")
    ax.set_title("kept snapshots per entity")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
