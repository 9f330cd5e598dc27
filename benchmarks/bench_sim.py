"""Household simulator: render time per frame, episode wall time and size on disk.

    python benchmarks/bench_sim.py                    # render ms/frame + a 32 s episode
    python benchmarks/bench_sim.py --duration 512     # a full reference-length episode
    python benchmarks/bench_sim.py --report data/episodes/ep1 data/episodes/ep2 ...

Render time is measured in this process (one core) on frames sampled from a planned 512 s
episode, at three resolutions. The episode run uses the default two render workers. The
machine's load average is printed too: these machines are shared, and timings are only
comparable within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def render_times(resolutions: list[tuple[int, int]], n_frames: int, seed: int = 1) -> None:
    import pybullet as pb

    from robolethe.sim.assets import prepare_models
    from robolethe.sim.kinematics import run_kinematics
    from robolethe.sim.render import FrameRenderer, pack_frames
    from robolethe.sim.robot import Person, Tiago
    from robolethe.sim.scene import build_scene, object_catalogue, room_layout
    from robolethe.sim.tasks import plan_episode

    specs, layout = object_catalogue(40), room_layout()
    with tempfile.TemporaryDirectory() as work:
        models = prepare_models(Path(work))
        scene = build_scene(models, layout, specs)
        tiago = Tiago(pb, scene.client, scene.robot)
        person = Person(pb, scene.client, scene.person)
        t0 = time.perf_counter()
        plan = plan_episode(tiago, person, layout, specs, seed, 512.0)
        t1 = time.perf_counter()
        kin = run_kinematics(plan, tiago, person, [s.name for s in specs])
        t2 = time.perf_counter()
        pb.disconnect(physicsClientId=scene.client)
        print(f"plan 512 s: {t1 - t0:.1f} s, kinematics of {len(kin.frame_times_ns)} frames: "
              f"{t2 - t1:.1f} s")
        rows = pack_frames(kin.frame_pose, kin.frame_joints, kin.person_arm, kin.object_poses,
                           kin.view_matrices)
        picks = np.linspace(0, len(rows) - 1, n_frames).round().astype(int)
        print(f"{'resolution':>10} {'mean ms':>8} {'median':>8} {'p90':>8}  "
              f"(one core, {n_frames} frames spread over the episode)")
        for width, height in resolutions:
            renderer = FrameRenderer(models, len(specs), width, height)
            renderer.render(rows[0])                     # warm-up
            times = []
            for f in picks:
                s = time.perf_counter()
                renderer.render(rows[f])
                times.append((time.perf_counter() - s) * 1e3)
            renderer.close()
            times.sort()
            print(f"{width:>5}x{height:<4} {statistics.mean(times):8.1f} "
                  f"{statistics.median(times):8.1f} {times[int(0.9 * len(times))]:8.1f}")


def episode_run(duration: float, seed: int, out: Path | None) -> Path:
    from robolethe.sim import simulate

    target = out or Path(tempfile.mkdtemp(prefix="bench-sim-")) / "ep"
    simulate(duration, seed, 40, target, progress=True, force=True)
    return target


def report(episodes: list[Path]) -> None:
    from robolethe.episode import EPISODE_JSON, GROUND_TRUTH, RAW_LTM

    print(f"{'episode':<24} {'seed':>4} {'dur s':>6} {'frames':>6} {'wall s':>7} "
          f"{'render+rec s':>12} {'ms/frame':>8} {'raw.ltm MB':>10} {'gt MB':>6} "
          f"{'KB/frame':>8}")
    for ep in episodes:
        meta = json.loads((ep / EPISODE_JSON).read_text())
        gen = meta["generation"]
        frames = meta["counts"]["Vision/ImageRGB/head_camera/rgb"]
        ltm = (ep / RAW_LTM).stat().st_size
        gt = (ep / GROUND_TRUTH).stat().st_size
        print(f"{str(ep):<24} {meta['seed']:>4} {meta['duration_s']:>6.0f} {frames:>6} "
              f"{gen['wall_time_s']:>7.1f} {gen['render_and_record_s']:>12.1f} "
              f"{1e3 * gen['render_and_record_s'] / frames:>8.1f} {ltm / 1e6:>10.1f} "
              f"{gt / 1e6:>6.2f} {ltm / frames / 1e3:>8.1f}")
        if meta["duration_s"] < 512:
            scale = 512 / meta["duration_s"]
            print(f"{'':<24} extrapolated to 512 s: ~{gen['wall_time_s'] * scale / 60:.1f} min, "
                  f"~{ltm * scale / 1e6:.0f} MB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=32.0,
                        help="length of the generated episode in seconds (default 32)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="keep the episode here")
    parser.add_argument("--frames", type=int, default=120, help="frames timed per resolution")
    parser.add_argument("--report", type=Path, nargs="+", default=None,
                        help="only report on existing episode directories")
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}, load average: "
          + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    if args.report:
        report(args.report)
        return
    render_times([(160, 120), (320, 240), (640, 480)], args.frames)
    ep = episode_run(args.duration, args.seed, args.out)
    report([ep])
    print("load average after: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
