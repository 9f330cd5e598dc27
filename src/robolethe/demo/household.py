"""``make demo``: the main job in small, and the point of robolethe.

A short simulated household episode is recorded twice:

1. through a **budget**: the memory may hold :data:`DEMO_BUDGET` of what the raw recording
   takes (an absolute cap, as "this robot may use 20 GB"); the online stage keeps
   :data:`DEMO_FILL` × that share by novelty (Eq. 1 with a budget-following threshold) and a
   sleep every :data:`DEMO_SLEEP_S` seconds forgets the least valuable snapshots until the
   memory fits (:func:`robolethe.eval.curves.fill_policy`);
2. through the paper's Table I row (``table1-16`` by default: online frequency and MSE
   similarity, then one sleep with normalised decay, Deep Episodic Memory encoding and the
   latent filter).

Every 2 s of the episode the robot is asked "where did I last see each object?", answered
from what the memory holds at that moment, and scored against the same episode without
forgetting; uniform subsampling (every n-th snapshot) and reservoir sampling at the same
bytes are asked the same questions (:func:`robolethe.eval.evaluate.run_evaluation`). The
report puts the three side by side and explains what the paper's row forgets.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import click

from robolethe.episode import is_episode
from robolethe.eval.evaluate import Evaluation
from robolethe.eval.queries import QueryResult
from robolethe.policy import Policy

__all__ = ["DEMO_BUDGET", "DEMO_FILL", "DEMO_SLEEP_S", "run_household_demo"]

#: The demo's budget: the share of the raw recording's bytes the memory may hold.
DEMO_BUDGET = 0.02
#: Online, the budget policy keeps this many times the budget's share (then evicts by value).
DEMO_FILL = 2.0
#: Episode seconds between the budget policy's sleeps (often: between two sleeps the memory
#: holds what the online stage kept since the last one on top of its cap).
DEMO_SLEEP_S = 2.0
#: Seconds between query times.
DEMO_EVERY_S = 2.0
#: The budget's coverage trace ratio (robolethe.budget.Budget.coverage; None: off), as in the
#: budget presets.
DEMO_COVERAGE: float | None = 0.1
#: The eviction value's age decay (robolethe.budget.Budget.age_decay), as in the presets.
DEMO_AGE_DECAY: float | None = 0.0
#: The camera budget's place size for eviction by what a frame last shows
#: (robolethe.budget.Budget.last_seen_m; None: off), as in the presets.
DEMO_LAST_SEEN_M: float | None = 0.5


def run_household_demo(out: Path, policy_name: str = "table1-16", duration_s: float = 40.0,
                       seed: int = 1, encoder_steps: int = 120) -> Path:
    """Run the demo into ``out``; returns the report's path. Reuses episode and encoder.

    Raises:
        RoboletheError: the policy is unknown, or simulating or sleeping failed.
    """
    from robolethe.encoders.episodes import train_on_episodes
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig
    from robolethe.eval.curves import fill_policy, fill_rates, share_caps
    from robolethe.eval.evaluate import needs_encoder, run_evaluation
    from robolethe.eval.evaluate_report import write_report
    from robolethe.eval.experiment import load_episode
    from robolethe.eval.queries import load_raw
    from robolethe.sim import simulate

    out.mkdir(parents=True, exist_ok=True)
    paper = Policy.load(policy_name)
    episode_dir = out / "episode"
    meta_ok = is_episode(episode_dir)
    if meta_ok and abs(load_episode(episode_dir).duration_s - duration_s) > 1e-6:
        meta_ok = False
    t0 = time.perf_counter()
    if not meta_ok:
        click.echo(f"1/4 simulating a {duration_s:g} s household episode (seed {seed}) ...")
        simulate(duration_s, seed, 40, episode_dir, progress=True, force=True)
    else:
        click.echo(f"1/4 reusing the episode in {episode_dir}")
    sim_s = time.perf_counter() - t0

    raw = load_raw(episode_dir)
    caps = share_caps(raw, DEMO_BUDGET)
    cap = sum(caps.values())
    budget = fill_policy(caps, min(1.0, DEMO_FILL * DEMO_BUDGET), fill_rates(raw),
                         name=f"budget-{100 * DEMO_BUDGET:g}pct", coverage=DEMO_COVERAGE,
                         age_decay=DEMO_AGE_DECAY, last_seen=DEMO_LAST_SEEN_M)
    click.echo(f"2/4 recording through a budget of {cap / 1e6:.2f} MB "
               f"({100 * DEMO_BUDGET:g} % of the {raw.total_nbytes / 1e6:.1f} MB recording), "
               "asking where each object was last seen every "
               f"{DEMO_EVERY_S:g} s ...")
    t0 = time.perf_counter()
    ev_budget = run_evaluation(episode_dir, budget, every_s=DEMO_EVERY_S,
                               sleep_every_s=DEMO_SLEEP_S, progress=True)
    write_report(ev_budget, out / "budget")
    budget_s = time.perf_counter() - t0

    model = None
    train_s = 0.0
    if needs_encoder(paper):
        encoder_path = out / "encoder.model"
        t0 = time.perf_counter()
        if encoder_path.exists():
            click.echo(f"3/4 reusing the encoder {encoder_path}")
            model = TrainedEncoder.load(encoder_path)
        else:
            click.echo(f"3/4 training the Deep Episodic Memory autoencoder ({encoder_steps} "
                       "steps) for the paper's latent filter ...")
            model = train_on_episodes([episode_dir],
                                      WAEConfig(steps=encoder_steps, max_frames=1200),
                                      progress=True)
            model.save(encoder_path)
        train_s = time.perf_counter() - t0
    else:
        click.echo(f"3/4 {paper.name} needs no encoder")
    click.echo(f"4/4 recording through the paper's {paper.name}, asking the same questions ...")
    t0 = time.perf_counter()
    ev_paper = run_evaluation(episode_dir, paper, encoder=model, every_s=DEMO_EVERY_S,
                              progress=True)
    write_report(ev_paper, out / paper.name)
    paper_s = time.perf_counter() - t0

    lines = _summary(ev_budget, ev_paper, duration_s, seed)
    lines += ["", f"Reports with plots: [budget]({'budget/report.md'}) (its timeline: "
              "![budget timeline](budget/timeline.png)), "
              f"[{paper.name}]({paper.name}/report.md).", "",
              f"Times on this machine: simulate {sim_s:.0f} s, budget run {budget_s:.0f} s, "
              f"train encoder {train_s:.0f} s, {paper.name} run {paper_s:.0f} s."]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    click.echo("")
    for line in lines:
        if line.startswith("|---") or line.startswith("#"):
            continue
        click.echo(line.replace("**", "").replace("`", ""))
    click.echo(f"\nreport: {path}")
    return path


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %" if math.isfinite(x) else "–"


def _history(*results: QueryResult) -> str:
    """Where-last-seen in the history view (mean over ``results``)."""
    vals = [r.history.where.accuracy for r in results if r.history is not None]
    return _pct(sum(vals) / len(vals)) if vals else "–"


def _end(ev: Evaluation, which: str) -> str:
    """The paper's task (where-last-seen at the end) as 'correct / asked'."""
    r = {"policy": ev.result, "uniform": ev.uniform}.get(which)
    rs = [r] if r is not None else ev.reservoirs
    asked = int(rs[0].where.per_query[-1, 0]) if rs[0].where.per_query.size else 0
    correct = sum(int(x.where.per_query[-1, 1]) for x in rs) / len(rs) if asked else 0
    return f"{correct:.3g}/{asked}"


def _summary(ev_budget: Evaluation, ev_paper: Evaluation, duration_s: float,
             seed: int) -> list[str]:
    """The report's head: the three methods at each policy's bytes, and why."""
    raw = ev_budget.raw
    lines = ["# robolethe demo: what a memory that forgets on purpose keeps", "",
             f"Episode: {duration_s:g} s simulated household (seed {seed}), "
             f"{len(ev_budget.detections.objects)} objects, {raw.n_snapshots} snapshots "
             f"({raw.total_nbytes / 1e6:.1f} MB): head camera 30 Hz, robot state 100 Hz. "
             f"Every {DEMO_EVERY_S:g} s the robot is asked where it last saw each object it "
             "had seen so far (correct: within 0.5 m of where the robot stood at the real "
             "last sighting), from what its memory holds at that moment.", "",
             "| memory | kept snapshots | kept bytes | live: where-last-seen as it was at each "
             "time | history: asked at the end about every past time | at the end (the "
             "paper's task) |",
             "|---|---|---|---|---|---|"]
    for ev, label in ((ev_budget, f"**{ev_budget.policy.name}** (budget)"),
                      (ev_paper, f"**{ev_paper.policy.name}** (the paper's row)")):
        r, u, rs = ev.result, ev.uniform, ev.reservoirs
        res_where = sum(x.where.accuracy for x in rs) / len(rs)
        lines += [f"| {label} | {_pct(r.share_snapshots)} | {_pct(r.share_bytes)} | "
                  f"**{_pct(r.where.accuracy)}** | **{_history(r)}** | {_end(ev, 'policy')} |",
                  f"| uniform subsampling at its bytes | {_pct(u.share_snapshots)} | "
                  f"{_pct(u.share_bytes)} | {_pct(u.where.accuracy)} | {_history(u)} | "
                  f"{_end(ev, 'uniform')} |",
                  f"| reservoir sampling at its bytes ({len(rs)} draws) | "
                  f"{_pct(sum(x.share_snapshots for x in rs) / len(rs))} | "
                  f"{_pct(sum(x.share_bytes for x in rs) / len(rs))} | {_pct(res_where)} | "
                  f"{_history(*rs)} | {_end(ev, 'reservoir')} |"]
    b = ev_budget.result
    u = ev_budget.uniform
    peak = _uniform_at_peak(ev_budget)
    lines += ["",
              f"**The budget** ({ev_budget.policy.name}): the memory may hold "
              f"{100 * DEMO_BUDGET:g} % of the recording's bytes. While recording it keeps "
              f"{DEMO_FILL:g}× that share, the snapshots most unlike the last ones kept "
              f"(novelty of Eq. 1 against a threshold that follows the budget); every "
              f"{DEMO_SLEEP_S:g} s a sleep forgets the least valuable snapshots until the "
              + ("memory fits: of the camera frames, those whose forgetting would change the "
                 "fewest answers to \"where did I last see this?\" (their colours, placed by "
                 "the robot's pose), of the robot state the ones most like their kept "
                 "neighbours. It " if DEMO_LAST_SEEN_M is not None else
                 "memory fits (redundant with their kept neighbours, old, never recalled). It ")
              +
              f"kept {_pct(b.share_snapshots)} of the snapshots and answered "
              f"{_pct(b.where.accuracy)} of the questions; keeping every n-th snapshot at the "
              f"same bytes answered {_pct(u.where.accuracy)}. Between two sleeps the memory "
              f"held up to {b.peak_over_end:.2f}× its final size; given that most "
              f"({_pct(peak.share_bytes)} of the bytes), uniform subsampling answered "
              f"{_pct(peak.where.accuracy)}. Asked at the end about every past time (the "
              f"history view: what the final memory still holds), it answered "
              f"{_history(b)}, uniform {_history(u)} and reservoir sampling "
              f"{_history(*ev_budget.reservoirs)}"
              + (f"; its coverage trace (coverage = {DEMO_COVERAGE:g}) keeps a snapshot of "
                 "every stretch of the past, coarser with age." if DEMO_COVERAGE else "."),
              "",
              _paper_text(ev_paper), "",
              "One demo episode proves little: `robolethe experiment --curves` measures every "
              "method at every budget on held-out episodes (docs/results.md)."]
    return lines


def _uniform_at_peak(ev: Evaluation) -> QueryResult:
    """Uniform subsampling given the most bytes the policy's memory held at any time."""
    from robolethe.eval import queries as Q

    r = ev.result
    share = min(1.0, r.share_bytes * r.peak_over_end) if math.isfinite(r.peak_over_end) \
        else r.share_bytes
    return Q.evaluate(Q.uniform_lifetimes(ev.raw, share), ev.raw, ev.detections,
                      every_s=r.every_s, tolerance_m=r.tolerance_m, episode=r.episode)


def _paper_text(ev: Evaluation) -> str:
    """What the paper's row did, in words, from its decay step (if any) and its numbers."""
    r = ev.result
    rule = ev.policy.rule_for(ev.raw.vision_id)
    decay = rule.offline.decay
    text = (f"**The paper's row** ({ev.policy.name}: {ev.policy.description}) keeps "
            f"{_pct(r.share_snapshots)} of the snapshots and answers "
            f"{_pct(r.where.accuracy)} of the questions over time, at the end "
            f"{_end(ev, 'policy')}.")
    a_min = getattr(decay, "a_min", None)
    if decay is not None and decay.mode == "normalized" and decay.function == "exponential" \
            and isinstance(a_min, (int, float)) and a_min > 1:
        forgotten = math.log(a_min)
        text += (f" Its normalised decay (a_min = {a_min:g}) forgets at the sleep every "
                 f"snapshot older than the first {100 * forgotten:.1f} % of the episode: "
                 "objects last seen there cannot be found afterwards, by design of the "
                 "mechanism, not by chance.")
    return text
