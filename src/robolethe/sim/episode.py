"""Generate raw household episodes (the folder's files and how to read them:
:mod:`robolethe.episode`).

Generation runs in three passes: plan the tasks (random choices from the seed), sample the
kinematics at the state and frame times, then render the frames in worker processes while
the main process commits state and frames to the memory in time order.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.episode import (
    CONTACT_SHEET,
    EPISODE_JSON,
    GROUND_TRUTH,
    JOINTS_ID,
    POSE_ID,
    RAW_LTM,
    VISION_ID,
)
from robolethe.sim.errors import SimError
from robolethe.sim.kinematics import (
    FRAME_HZ,
    HELD_BY_PERSON,
    HELD_BY_ROBOT,
    MOVING,
    NS,
    RESTING,
    STATE_HZ,
    Kinematics,
    run_kinematics,
)
from robolethe.sim.render import Camera, FrameRenderer, init_worker, pack_frames, render_chunk
from robolethe.sim.robot import JOINT_NAMES, Person, Tiago
from robolethe.sim.scene import build_scene, object_catalogue, room_layout
from robolethe.sim.tasks import Plan, TaskRequest, check_profile, plan_episode

GENERATOR_VERSION = "1.0"



#: 320×240 is the default: at 2 m a cup is about 13 px wide, enough for a colour detector,
#: and TinyRenderer draws it on one core in tens of milliseconds (benchmarks/RESULTS.md,
#: "Simulator").
DEFAULT_RESOLUTION = (320, 240)
MAX_OBJECTS = 40
#: Frames per task sent to a render worker (amortises the inter-process copy).
CHUNK = 24


def _check_inputs(duration_s: float, seed: int, n_objects: int,
                  resolution: tuple[int, int], workers: int, profile: str) -> None:
    check_profile(profile)
    if not (isinstance(duration_s, (int, float)) and 0 < duration_s <= 24 * 3600):
        raise SimError(f"duration must be in (0, 86400] seconds, got {duration_s!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SimError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(n_objects, bool) or not isinstance(n_objects, (int, np.integer)) or \
            not 1 <= n_objects <= MAX_OBJECTS:
        raise SimError(f"objects must be in 1..{MAX_OBJECTS}, got {n_objects!r}")
    width, height = resolution
    if not (16 <= width <= 1920 and 16 <= height <= 1440):
        raise SimError(f"resolution must be between 16×16 and 1920×1440, got {width}×{height}")
    if not 1 <= workers <= 64:
        raise SimError(f"workers must be in 1..64, got {workers}")


def _prepare_out_dir(out_dir: Path, force: bool) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise SimError(f"{out_dir} exists and is not a directory")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not force:
            raise SimError(f"{out_dir} is not empty; choose another directory or pass "
                           "force=True (--force) to replace the episode in it")
        for name in (RAW_LTM, RAW_LTM + "-wal", RAW_LTM + "-shm", GROUND_TRUTH, EPISODE_JSON,
                     CONTACT_SHEET):
            (out_dir / name).unlink(missing_ok=True)
    out_dir.mkdir(parents=True, exist_ok=True)


def _progress_bar(enabled: bool, total: float, desc: str, unit: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled, dynamic_ncols=True)


def simulate(duration_s: float, seed: int, n_objects: int = MAX_OBJECTS,
             out_dir: str | Path = "episode", resolution: tuple[int, int] = DEFAULT_RESOLUTION,
             progress: bool = True, workers: int = 2, *, force: bool = False,
             script: Sequence[TaskRequest] = (), contact_sheet: bool = True,
             profile: str = "household") -> Path:
    """Generate a raw household episode.

    Args:
        duration_s: episode length in seconds (the paper's episodes: 512).
        seed: all random choices (object placement, tasks) derive from it.
        n_objects: how many of the 40 household objects are in the room (23: the paper's
            real-robot variant).
        out_dir: the episode directory (created; must be empty unless ``force``).
        resolution: head-camera image (width, height) in pixels.
        progress: show progress bars.
        workers: render processes (1: render in this process).
        force: replace an episode already in ``out_dir``.
        script: tasks to do first (e.g. ``[TaskRequest("fetch")]``); random tasks follow.
        contact_sheet: also write ``contact_sheet.png``.
        profile: the task mix after the script, one of
            :data:`~robolethe.sim.tasks.PROFILES`. ``household`` (the default, the paper's
            episodes): long looks, fetches, observation, idling. ``glimpses``: brief looks
            (head flicks and sweeps at places seen before, the head lowered in between) and
            objects moved often by others, so that an object's last sighting is often a few
            frames long. The same seed places the objects the same way in both.

    Returns:
        The episode directory.

    Raises:
        SimError: bad arguments (an unknown ``profile`` among them), a non-empty
            ``out_dir`` without ``force``, missing models.
        robolethe.extras.MissingExtraError: the ``sim`` extra (pybullet, the robot models)
            is not installed.
    """
    from robolethe.extras import require
    from robolethe.memory import Memory

    require("sim", "robolethe.sim.simulate")
    resolution = (int(resolution[0]), int(resolution[1]))
    _check_inputs(duration_s, seed, n_objects, resolution, workers, profile)
    out = Path(out_dir)
    _prepare_out_dir(out, force)
    started = time.perf_counter()
    timings: dict[str, float] = {}
    width, height = resolution
    specs = object_catalogue(n_objects)
    names = [s.name for s in specs]
    layout = room_layout()
    with ExitStack() as stack:
        work = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="robolethe-sim-")))
        from robolethe.sim.assets import load_pybullet, prepare_models

        models = prepare_models(work)
        # Start the render workers before this process opens its own pybullet client, so
        # that forked workers inherit none; they build their scenes while we plan.
        pool = _start_pool(models, n_objects, width, height, workers, stack)
        pb = load_pybullet()

        scene = build_scene(models, layout, specs)
        stack.callback(pb.disconnect, physicsClientId=scene.client)
        tiago = Tiago(pb, scene.client, scene.robot)
        person = Person(pb, scene.client, scene.person)

        t0 = time.perf_counter()
        with _progress_bar(progress, float(duration_s), "planning tasks", "s") as bar:
            def planned(t: float) -> None:
                bar.n = round(min(t, duration_s), 1)
                bar.refresh()
            plan = plan_episode(tiago, person, layout, specs, seed, float(duration_s), script,
                                planned, profile=profile)
        timings["plan_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        with _progress_bar(progress, int(np.ceil(duration_s * FRAME_HZ)), "kinematics",
                           "frame") as bar:
            def sampled(done: int) -> None:
                bar.update(done - bar.n)
            kin = run_kinematics(plan, tiago, person, names, sampled)
        timings["kinematics_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        n_frames = len(kin.frame_times_ns)
        rows = pack_frames(kin.frame_pose, kin.frame_joints, kin.person_arm,
                           kin.object_poses, kin.view_matrices)
        pixels = np.zeros((n_frames, n_objects), dtype=np.int32)
        boxes = np.full((n_frames, n_objects, 4), -1, dtype=np.int16)
        frames = _render_frames(rows, models, n_objects, width, height, pool, stack)
        with Memory(out / RAW_LTM, policy="none", ledger=False) as memory, \
                _progress_bar(progress, n_frames, "rendering + recording", "frame") as bar:
            state_i = 0
            n_states = len(kin.state_times_ns)
            for f, (rgb, px, bb) in enumerate(frames):
                t_frame = int(kin.frame_times_ns[f])
                # Robot state first, up to and including the frame's time: the same order a
                # live robot's memory would see, and the order replay reproduces.
                while state_i < n_states and kin.state_times_ns[state_i] <= t_frame:
                    _commit_state(memory, kin, state_i)
                    state_i += 1
                memory.commit(VISION_ID, t_frame, {"image": rgb})
                pixels[f], boxes[f] = px, bb
                bar.update(1)
            while state_i < n_states:
                _commit_state(memory, kin, state_i)
                state_i += 1
        timings["render_and_record_s"] = time.perf_counter() - t0

    _save_ground_truth(out / GROUND_TRUTH, names, kin, pixels, boxes, plan,
                       Camera.for_resolution(width, height))
    timings["total_s"] = time.perf_counter() - started
    meta = _episode_json(duration_s, seed, specs, plan, kin, resolution, workers, timings,
                         out, layout)
    (out / EPISODE_JSON).write_text(json.dumps(meta, indent=2) + "\n")
    if contact_sheet:
        from robolethe.sim.preview import write_contact_sheet

        write_contact_sheet(out)
    return out


def _commit_state(memory: Any, kin: Kinematics, i: int) -> None:
    t = int(kin.state_times_ns[i])
    memory.commit(POSE_ID, t, {"pose": kin.global_pose[i].copy()})
    memory.commit(JOINTS_ID, t, {"positions": kin.joints[i].copy()})


def _start_pool(models: Any, n_objects: int, width: int, height: int, workers: int,
                stack: ExitStack) -> Any:
    """A pool of render workers (None for ``workers == 1``)."""
    if workers == 1:
        return None
    # "fork" where the platform has it: no re-import of the caller's __main__ (a script
    # without a main guard would otherwise recurse) and a fast start. Elsewhere "spawn".
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    pool = multiprocessing.get_context(method).Pool(
        workers, initializer=init_worker,
        initargs=(str(models.tiago), str(models.person), n_objects, width, height))
    stack.callback(pool.terminate)
    return pool


def _render_frames(rows: np.ndarray, models: Any, n_objects: int, width: int, height: int,
                   pool: Any, stack: ExitStack
                   ) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Frames in order, drawn by the pool's workers (or here when there is no pool)."""
    if pool is None:
        renderer = FrameRenderer(models, n_objects, width, height)
        stack.callback(renderer.close)
        for row in rows:
            yield renderer.render(row)
        return
    chunks = [rows[i:i + CHUNK] for i in range(0, len(rows), CHUNK)]
    for rgb, px, bb in pool.imap(render_chunk, chunks):
        for k in range(len(rgb)):
            yield rgb[k], px[k], bb[k]
    pool.close()
    pool.join()


def _events(plan: Plan, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    codes = {"rest": RESTING, "robot": HELD_BY_ROBOT, "person": HELD_BY_PERSON, "move": MOVING}
    events = sorted((phase.start, k, codes[phase.kind]) for k, name in enumerate(names)
                    for phase in plan.phases[name][1:])
    times = np.array([round(t * NS) for t, _, _ in events], dtype=np.int64)
    objects = np.array([k for _, k, _ in events], dtype=np.int32)
    kinds = np.array([c for _, _, c in events], dtype=np.int8)
    return times, objects, kinds


def _save_ground_truth(path: Path, names: list[str], kin: Kinematics, pixels: np.ndarray,
                       boxes: np.ndarray, plan: Plan, camera: Camera) -> None:
    event_t, event_obj, event_kind = _events(plan, names)
    intrinsics = np.array([[camera.fx, 0, camera.cx], [0, camera.fy, camera.cy], [0, 0, 1.0]])
    np.savez_compressed(
        path,
        object_names=np.array(names),
        frame_times_ns=kin.frame_times_ns,
        object_poses=kin.object_poses,
        holder=kin.holder,
        visible_pixels=pixels,
        bbox=boxes,
        camera_poses=kin.camera_poses,
        robot_pose=kin.frame_pose,
        intrinsics=intrinsics,
        event_times_ns=event_t,
        event_object=event_obj,
        event_holder=event_kind,
    )


def _episode_json(duration_s: float, seed: int, specs: list[Any], plan: Plan, kin: Kinematics,
                  resolution: tuple[int, int], workers: int, timings: dict[str, float],
                  out: Path, layout: Any) -> dict[str, Any]:
    import platform

    import robolethe

    width, height = resolution
    camera = Camera.for_resolution(width, height)
    objects = []
    for spec in specs:
        surface, pose = plan.initial[spec.name]
        entry = spec.to_json()
        entry["initial_surface"] = surface
        entry["initial_place"] = layout.surfaces[surface].place
        entry["initial_pose"] = [round(float(v), 6) for v in pose]
        objects.append(entry)
    places = {name: {"kind": p.kind,
                     "stations": [[s.x, s.y, round(s.yaw, 6)] for s in p.stations],
                     "surfaces": list(p.surfaces)} for name, p in layout.places.items()}
    hs = plan.handover_station
    places["handover"]["stations"] = [[float(hs.x), float(hs.y), round(float(hs.yaw), 6)]]
    return {
        "generator": "robolethe.sim", "generator_version": GENERATOR_VERSION,
        "robolethe_version": robolethe.__version__,
        "seed": int(seed), "duration_s": float(duration_s), "n_objects": len(specs),
        "profile": plan.profile,
        "time_origin": "episode start (t = 0 ns); times are simulated, not wall clock",
        "resolution": [width, height],
        "rates_hz": {VISION_ID: FRAME_HZ, POSE_ID: STATE_HZ, JOINTS_ID: STATE_HZ},
        "entities": {
            VISION_ID: {"image": f"uint8[{height}, {width}, 3] RGB"},
            POSE_ID: {"pose": "float64[3] x, y (m), yaw (rad) in the room frame"},
            JOINTS_ID: {"positions": f"float64[{len(JOINT_NAMES)}] in joint_names order"},
        },
        "counts": {VISION_ID: int(len(kin.frame_times_ns)),
                   POSE_ID: int(len(kin.state_times_ns)),
                   JOINTS_ID: int(len(kin.state_times_ns))},
        "robot": "TIAGo (PAL Robotics), URDF from example-robot-data",
        "joint_names": list(JOINT_NAMES),
        "camera": {"link": "xtion_rgb_optical_frame", **camera.to_json()},
        "objects": objects,
        "places": places,
        "room": {"x_m": [-4.0, 4.0], "y_m": [-3.0, 3.0]},
        "tasks": [t.to_json() for t in plan.tasks],
        "relocations": [r.to_json() for r in plan.relocations],
        "ground_truth": {
            "file": GROUND_TRUTH,
            "holder_codes": {"resting": RESTING, "robot": HELD_BY_ROBOT,
                             "person": HELD_BY_PERSON, "moving": MOVING},
            "note": "poses of each object's bottom centre [x, y, z, qx, qy, qz, qw] at every "
                    "frame; visible_pixels from the renderer's segmentation mask",
        },
        "generation": {
            "wall_time_s": round(timings["total_s"], 2),
            **{k: round(v, 2) for k, v in timings.items() if k != "total_s"},
            "workers": workers, "cpu_count": os.cpu_count(),
            "python": platform.python_version(), "platform": platform.platform(),
            "renderer": "pybullet TinyRenderer (CPU)",
        },
        "raw_ltm_bytes": (out / RAW_LTM).stat().st_size,
    }
