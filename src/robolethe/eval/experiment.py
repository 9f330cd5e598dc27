"""The paper's experiments: Table I rows 1–16 with sweeps, Fig. 4, a uniform baseline.

For every episode:

1. The reference: the localization task on the raw episode (policy ``none``).
2. Single mechanisms (rows 1–5): the whole grid of :data:`~robolethe.eval.rows.GRIDS`.
3. Combinations (rows 6–16): every mechanism takes its single-mechanism best and the next
   less aggressive grid value (2^k settings; a combination rarely tolerates more than each
   part alone), plus the paper's parameters.
4. Per row, the most aggressive setting (smallest kept share of snapshots) that still finds
   every object correctly; optionally that setting runs once more end to end, exactly as a
   user would (replay through the online filters, then one ``sleep`` with vacuum).
5. A uniform-subsampling baseline at each row's kept share: evenly spaced snapshots of the
   raw episode, per entity.

During the sweep a row's stages run separately — online filters (one replay per distinct
online setting), then decay + encoding, then the latent filter — which is exactly what one
``sleep`` does in that order, so each stage's result is shared by the settings after it.
Detections are cached per recorded frame (see
:class:`~robolethe.eval.localization.DetectionCache`: kept frames are byte-identical to the
recorded ones); latents are never cached.
"""

from __future__ import annotations

import itertools
import json
import shutil
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from robolethe.episode import EPISODE_JSON, GROUND_TRUTH, RAW_LTM
from robolethe.errors import RoboletheError
from robolethe.eval.detector import ColourPairDetector, ObjectModel
from robolethe.eval.localization import DetectionCache, Score, Sighting, last_seen, score
from robolethe.eval.rows import GRIDS, OFFLINE, ONLINE, ROWS, Row, policy_for
from robolethe.feed import feed
from robolethe.ids import MemoryID
from robolethe.memory import Memory
from robolethe.offline.sleep import sleep
from robolethe.policy import Policy
from robolethe.recall import open_ltm
from robolethe.snapshot import Snapshot
from robolethe.store import SQLiteWriter, copy_ltm, remove_ltm

Params = dict[str, float]


@dataclass
class Episode:
    """A raw episode loaded for the experiment."""

    name: str
    dir: Path
    duration_s: float
    models: list[ObjectModel]
    raw_counts: dict[MemoryID, int]
    raw_bytes: dict[MemoryID, int]
    stream: list[tuple[str, Snapshot]] = field(default_factory=list, repr=False)
    reference: dict[str, Sighting | None] = field(default_factory=dict)
    cache: DetectionCache = field(default_factory=DetectionCache, repr=False)

    @property
    def raw_ltm(self) -> Path:
        return self.dir / RAW_LTM


@dataclass
class Measurement:
    """One setting on one episode: what was kept and how the task went."""

    episode: str
    row: int
    params: Params
    kept: dict[str, int]
    kept_bytes: dict[str, int]
    share: dict[str, float]
    share_bytes: dict[str, float]
    online_s: float
    offline_s: float
    score: Score
    stage: str = "sweep"

    def to_json(self) -> dict[str, Any]:
        return {"episode": self.episode, "row": self.row, "params": self.params,
                "stage": self.stage, "kept": self.kept, "kept_bytes": self.kept_bytes,
                "share": self.share, "share_bytes": self.share_bytes,
                "online_s": self.online_s, "offline_s": self.offline_s,
                "score": self.score.to_json()}


def load_episode(directory: Path) -> Episode:
    """Read an episode directory written by ``robolethe simulate``."""
    meta = json.loads((directory / EPISODE_JSON).read_text())
    models = [ObjectModel.from_json(o) for o in meta["objects"]]
    with open_ltm(directory / RAW_LTM) as ltm:
        infos = {e: ltm.info(e) for e in ltm.entities()}
    return Episode(directory.name, directory, float(meta["duration_s"]), models,
                   {e: i.stored for e, i in infos.items()},
                   {e: i.stored_nbytes for e, i in infos.items()})


#: What the evaluation reads of an episode's ground truth.
_GROUND_TRUTH_KEYS = ("object_names", "frame_times_ns", "visible_pixels")


def check_episode(directory: Path, ground_truth: bool = False) -> None:
    """Refuse a folder that is not a whole episode ``robolethe simulate`` wrote.

    Reads only ``episode.json``, the raw LTM's header and (with ``ground_truth``) the
    names in ``ground_truth.npz``, so that a bad folder fails before any long work.

    Raises:
        RoboletheError: naming the folder and what is missing or malformed.
    """
    import zipfile

    hint = "make one with `robolethe simulate`"
    if not (directory / RAW_LTM).is_file():
        raise RoboletheError(f"{directory} is not an episode folder (no {RAW_LTM}); {hint}")
    if not (directory / EPISODE_JSON).is_file():
        raise RoboletheError(f"{directory} is not a finished episode (no {EPISODE_JSON}); "
                             f"{hint}")
    try:
        load_episode(directory)
    except RoboletheError as err:
        raise RoboletheError(f"{directory} is not a usable episode: {err}") from err
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        # UnicodeDecodeError and json's errors are ValueErrors; a missing key a KeyError
        raise RoboletheError(f"{directory}: {EPISODE_JSON} is not one `robolethe simulate` "
                             f"writes ({type(err).__name__}: {err})") from err
    if ground_truth:
        import numpy as np

        path = directory / GROUND_TRUTH
        try:
            with np.load(path, allow_pickle=False) as data:
                missing = [k for k in _GROUND_TRUTH_KEYS if k not in data.files]
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
            raise RoboletheError(f"{directory}: cannot read {GROUND_TRUTH} "
                                 f"({type(err).__name__}: {err})") from err
        if missing:
            raise RoboletheError(f"{directory}: {GROUND_TRUTH} lacks {', '.join(missing)}")


def _load_stream(ep: Episode) -> None:
    """Decode the whole raw episode into RAM once; every replay then starts from memory."""
    if ep.stream:
        return
    from robolethe.episode import iter_episode

    ep.stream = [(str(eid), snap) for eid, snap in iter_episode(ep.dir, with_data=True)]


class Runner:
    """Runs settings on episodes, sharing each stage's result between settings."""

    def __init__(self, out: Path, encoder: Any, detector_for: Callable[[Episode], Any],
                 tolerance_m: float = 0.5, capacity: int = 100, progress: bool = True,
                 cache_detections: bool = True) -> None:
        self.work = out / "work"
        self.work.mkdir(parents=True, exist_ok=True)
        self.encoder = encoder
        self.detector_for = detector_for
        self.tolerance_m = tolerance_m
        self.capacity = capacity
        self.progress = progress
        self.cache_detections = cache_detections
        self._online: dict[tuple[str, str], tuple[Path, float]] = {}
        self._staged: dict[tuple[str, ...], tuple[Path, float]] = {}
        self._detectors: dict[str, Any] = {}

    # --- stages --------------------------------------------------------------------------

    def detector(self, ep: Episode) -> Any:
        if ep.name not in self._detectors:
            self._detectors[ep.name] = self.detector_for(ep)
        return self._detectors[ep.name]

    def reference(self, ep: Episode) -> dict[str, Sighting | None]:
        if not ep.reference:
            with open_ltm(ep.raw_ltm) as ltm:
                ep.reference = last_seen(ltm, self.detector(ep), [m.name for m in ep.models],
                                         cache=ep.cache if self.cache_detections else None)
        return ep.reference

    def online(self, ep: Episode, policy: Policy) -> tuple[Path, float]:
        """Replay the episode through the policy's online filters: (LTM, filter seconds)."""
        if not policy.has_online:
            return ep.raw_ltm, 0.0
        key = (ep.name, policy.signature())
        if key not in self._online:
            _load_stream(ep)
            path = self.work / ep.name / f"online-{key[1]}.ltm"
            path.parent.mkdir(parents=True, exist_ok=True)
            self._online[key] = (path, replay_stream(ep.stream, path, policy, self.capacity))
        return self._online[key]

    def offline(self, ep: Episode, source: Path, policy: Policy, tag: str) -> tuple[Path, float]:
        """Run ``policy``'s offline steps on a copy of ``source``: (LTM, sleep seconds)."""
        key = (ep.name, str(source), policy.signature())
        if key not in self._staged:
            path = self.work / ep.name / f"{tag}-{policy.signature()}-{source.stem}.ltm"
            path.parent.mkdir(parents=True, exist_ok=True)  # a row without online filters
            remove_ltm(path)
            _copy_ltm(source, path)
            report = sleep(path, policy, encoder=self.encoder, reclaim=False, progress=False)
            self._staged[key] = (path, report.total_seconds)
        return self._staged[key]

    def measure(self, ep: Episode, ltm_path: Path, row: int, params: Params, online_s: float,
                offline_s: float, stage: str = "sweep") -> Measurement:
        with open_ltm(ltm_path) as ltm:
            kept = {str(e): ltm.count(e) for e in ep.raw_counts if ltm.has_entity(e)}
            kept_bytes = {str(e): ltm.info(e).stored_nbytes for e in ep.raw_counts
                          if ltm.has_entity(e)}
            answers = last_seen(ltm, self.detector(ep), [m.name for m in ep.models],
                                cache=ep.cache if self.cache_detections else None)
        return Measurement(ep.name, row, dict(params), kept, kept_bytes,
                           _shares(kept, {str(k): v for k, v in ep.raw_counts.items()}),
                           _shares(kept_bytes, {str(k): v for k, v in ep.raw_bytes.items()}),
                           online_s, offline_s,
                           score(answers, self.reference(ep), self.tolerance_m), stage)

    # --- one setting of one row ----------------------------------------------------------

    def run(self, ep: Episode, row: Row, params: Params) -> Measurement:
        """Run ``row`` with ``params`` on ``ep`` through the staged pipeline."""
        on_policy = policy_for(row, params, only=ONLINE)
        source, online_s = self.online(ep, on_policy)
        offline_s = 0.0
        if "decay" in row.params:
            source, s = self.offline(ep, source, policy_for(row, params, only=("decay",),
                                                            encode="latent" in row.params),
                                     "decay")
            offline_s += s
        elif "latent" in row.params:
            source, s = self.offline(ep, source, policy_for(row, params, only=(), encode=True),
                                     "encode")
            offline_s += s
        if "latent" in row.params:
            source, s = self.offline(ep, source, policy_for(row, params, only=("latent",),
                                                            encode=False), "latent")
            offline_s += s
        return self.measure(ep, source, row.number, params, online_s, offline_s)

    def run_end_to_end(self, ep: Episode, row: Row, params: Params) -> Measurement:
        """The user's way, timed: replay through the full policy, then one ``sleep``."""
        _load_stream(ep)
        policy = policy_for(row, params)
        path = self.work / ep.name / f"final-row{row.number}.ltm"
        path.parent.mkdir(parents=True, exist_ok=True)
        if policy.has_online:
            online_s = replay_stream(ep.stream, path, policy, self.capacity)
        else:
            remove_ltm(path)
            _copy_ltm(ep.raw_ltm, path)
            online_s = 0.0
        offline_s = 0.0
        if policy.has_offline:
            report = sleep(path, policy, encoder=self.encoder, reclaim=True, progress=False)
            offline_s = report.total_seconds
        m = self.measure(ep, path, row.number, params, online_s, offline_s, stage="final")
        remove_ltm(path)
        return m

    def uniform_baseline(self, ep: Episode, like: Measurement) -> Measurement:
        """Evenly spaced snapshots of the raw episode at ``like``'s kept share, per entity."""
        path = self.work / ep.name / "uniform.ltm"
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_ltm(path)
        _copy_ltm(ep.raw_ltm, path)
        with SQLiteWriter(path, create=False) as store:
            for eid, n_raw in ep.raw_counts.items():
                n_keep = like.kept.get(str(eid), 0)
                times = store.times(eid)
                keep = np.unique(np.round(np.linspace(0, n_raw - 1, n_keep)).astype(int)) \
                    if n_keep else np.zeros(0, int)
                doomed = np.setdiff1d(np.arange(n_raw), keep)
                store.delete(eid, times[doomed].tolist())
        m = self.measure(ep, path, like.row, like.params, 0.0, 0.0, stage="uniform")
        remove_ltm(path)
        return m

    def cleanup(self, ep: Episode) -> None:
        """Free the episode's RAM and intermediate files."""
        ep.stream = []
        shutil.rmtree(self.work / ep.name, ignore_errors=True)
        self._online = {k: v for k, v in self._online.items() if k[0] != ep.name}
        self._staged = {k: v for k, v in self._staged.items() if k[0] != ep.name}


def _shares(kept: dict[str, int], raw: dict[str, int]) -> dict[str, float]:
    out: dict[str, float] = {}
    by_memory: dict[str, list[int]] = {}
    for eid, n in raw.items():
        k = kept.get(eid, 0)
        by_memory.setdefault(eid.split("/")[0], [0, 0])
        by_memory[eid.split("/")[0]][0] += k
        by_memory[eid.split("/")[0]][1] += n
    for memory, (k, n) in by_memory.items():
        out[memory] = k / n if n else float("nan")
    k_all = sum(v[0] for v in by_memory.values())
    n_all = sum(v[1] for v in by_memory.values())
    out["total"] = k_all / n_all if n_all else float("nan")
    return out


def replay_stream(stream: Iterable[tuple[str, Snapshot]], path: Path, policy: Policy,
                  capacity: int = 100) -> float:
    """Commit a loaded episode into a fresh LTM through ``policy``; returns filter seconds."""
    remove_ltm(path)
    with Memory(path, policy=policy, capacity=capacity) as mem:
        feed(mem, ((eid, snap.time_ns, snap.fields or {}) for eid, snap in stream))
        return mem.filter_seconds


def _copy_ltm(src: Path, dst: Path) -> None:
    copy_ltm(src, dst)


# --- the search ------------------------------------------------------------------------------

def candidates(mechanism: str, best: float | None, grid: Sequence[float], width: int = 3
               ) -> list[float]:
    """The best value and the next less aggressive ones (or the least aggressive if none)."""
    if best is None:
        return list(grid[:max(1, width - 1)])
    values = sorted(set(grid) | {best})  # the best may be the paper's value, off the grid
    i = values.index(best)
    return values[max(0, i - width + 1):i + 1]


def most_aggressive(results: Iterable[Measurement]) -> Measurement | None:
    """The all-correct result with the smallest kept share of snapshots."""
    ok = [m for m in results if m.score.all_correct]
    return min(ok, key=lambda m: (m.share["total"], m.share.get("Vision", 0))) if ok else None


@dataclass
class Config:
    """What the experiment sweeps."""

    grids: dict[str, tuple[float, ...]] = field(default_factory=lambda: dict(GRIDS))
    width: int = 2
    rows: tuple[int, ...] = tuple(ROWS)
    #: rerun each row's chosen setting end to end (one replay + one sleep, with vacuum);
    #: otherwise the chosen setting's staged run is reported (same stages, times summed)
    end_to_end: bool = True


def run_experiment(episodes: Sequence[Episode], runner: Runner, config: Config,
                   log: Callable[[str], None] = print,
                   on_episode: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run every row on every episode; return everything measured (``results.json``).

    ``on_episode`` receives the results so far after each episode (a long run keeps its
    partial results if interrupted).
    """
    sweep: list[Measurement] = []
    finals: list[Measurement] = []
    uniform: list[Measurement] = []
    paper: list[Measurement] = []
    bar = tqdm(total=len(episodes) * len(config.rows), desc="rows", unit="row",
               disable=not runner.progress)
    for ep in episodes:
        ref = runner.reference(ep)
        seen = sum(v is not None for v in ref.values())
        log(f"{ep.name}: {ep.duration_s:g} s, reference finds {seen}/{len(ref)} objects")
        solo_best: dict[str, float | None] = {}
        for number in config.rows:
            row = ROWS[number]
            settings: list[Params] = []
            if len(row.mechanisms) == 1:
                (mech,) = row.mechanisms
                settings = [{mech: v} for v in config.grids[mech]]
            else:
                per_mech = [candidates(m, solo_best.get(m), config.grids[m], config.width)
                            for m in row.mechanisms]
                # one value per mechanism in each combination
                settings = [dict(zip(row.mechanisms, combo, strict=True))
                            for combo in itertools.product(*per_mech)]
            settings.append(dict(row.params))  # the paper's own parameters
            results = []
            for params in tqdm(settings, desc=f"{ep.name} row {number}", leave=False,
                               disable=not runner.progress):
                m = runner.run(ep, row, params)
                results.append(m)
                if params == dict(row.params):
                    pm = Measurement(**{**m.__dict__, "stage": "paper"})
                    paper.append(pm)
            sweep.extend(results)
            best = most_aggressive(results)
            if len(row.mechanisms) == 1:
                solo = row.mechanisms[0]
                solo_best[solo] = None if best is None else best.params[solo]
            chosen = best.params if best is not None else dict(row.params)
            if config.end_to_end:
                final = runner.run_end_to_end(ep, row, chosen)
            else:
                final = next(m for m in results if m.params == chosen)
                final = Measurement(**{**final.__dict__})
            final.stage = "final" if best is not None else "final-not-100"
            finals.append(final)
            uniform.append(runner.uniform_baseline(ep, final))
            vision = 100 * final.share.get("Vision", 0)
            log(f"  row {number:>2} {row.label():<28} {_fmt_params(chosen):<40} kept "
                f"{100 * final.share['total']:6.2f} % (vision {vision:6.2f} %)"
                f" correct {final.score.correct}/{final.score.total}"
                + ("" if best is not None else "  (no setting reached 100 %)"))
            bar.update()
        runner.cleanup(ep)
        if on_episode is not None:
            on_episode(_results(episodes[:episodes.index(ep) + 1], runner, config, finals,
                                uniform, paper, sweep))
    bar.close()
    return _results(episodes, runner, config, finals, uniform, paper, sweep)


def _results(episodes: Sequence[Episode], runner: Runner, config: Config,
             finals: list[Measurement], uniform: list[Measurement], paper: list[Measurement],
             sweep: list[Measurement]) -> dict[str, Any]:
    return {
        "episodes": [{"name": e.name, "dir": str(e.dir), "duration_s": e.duration_s,
                      "raw_counts": {str(k): v for k, v in e.raw_counts.items()},
                      "raw_bytes": {str(k): v for k, v in e.raw_bytes.items()},
                      "reference": {k: (None if v is None else [v.time_ns, v.position])
                                    for k, v in e.reference.items()}} for e in episodes],
        "grids": {k: list(v) for k, v in config.grids.items()},
        "tolerance_m": runner.tolerance_m,
        "final": [m.to_json() for m in finals],
        "uniform": [m.to_json() for m in uniform],
        "paper_params": [m.to_json() for m in paper],
        "sweep": [m.to_json() for m in sweep],
    }


def _fmt_params(params: Params) -> str:
    units = {"frequency": " ms", "mse": "", "cosine": "", "decay": "", "latent": ""}
    names = {"frequency": "δ_wait", "mse": "d_min", "cosine": "d_min", "decay": "a_min",
             "latent": "a_min,latent"}
    return ", ".join(f"{names[k]}={v:g}{units[k]}" for k, v in params.items())


def detector_for_episode(ep: Episode) -> ColourPairDetector:
    return ColourPairDetector(ep.models)


__all__ = ["Config", "Episode", "Measurement", "Runner", "candidates", "detector_for_episode",
           "load_episode", "most_aggressive", "run_experiment", "OFFLINE"]
