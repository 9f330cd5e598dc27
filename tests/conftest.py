from __future__ import annotations

import os
from typing import Any

import pytest
from hypothesis import HealthCheck, settings

from helpers import Built, build_episode, ingest_raw, make_robot_bag, write_episode

# CI runs on 2 shared cores: fewer examples, no deadline (timing is not what we test).
settings.register_profile("ci", max_examples=60, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


# --- test data several files use, built once per session (tests/helpers.py) ------------------
# Each fixture is a helpers.Built: called with a destination (and a key), it copies what it
# built there, so each test file still gets files of its own to write into.


@pytest.fixture(scope="session")
def tiny_episode(tmp_path_factory: pytest.TempPathFactory) -> Built:
    """``tiny_episode(dest, seed)``: a copy of helpers.write_episode(seed) (eval.queries,
    eval.curves), each seed written once."""
    return Built(tmp_path_factory.mktemp("tiny-episode"), write_episode, "ep")


@pytest.fixture(scope="session")
def robot_bag(tmp_path_factory: pytest.TempPathFactory) -> Built:
    """``robot_bag(dest)``: a copy of helpers.make_robot_bag's 3 s MCAP (dest: an .mcap)."""
    return Built(tmp_path_factory.mktemp("robot-bag"), make_robot_bag, "robot.mcap")


@pytest.fixture(scope="session")
def robot_raw_ltm(robot_bag: Built, tmp_path_factory: pytest.TempPathFactory) -> Built:
    """``robot_raw_ltm(dest)``: a copy of the robot bag ingested with policy none."""
    root = tmp_path_factory.mktemp("robot-raw")
    return Built(root, lambda out: ingest_raw(robot_bag(root / "robot.mcap"), out), "raw.ltm")


@pytest.fixture(scope="session")
def tiny_encoder() -> Any:
    """An untrained (seeded) WAE on 16 px frames, 8-d latents, 8 base channels; shared, so
    not to be changed (its weights are frozen; leave ``num_threads`` and ``train_info``)."""
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig

    return TrainedEncoder.untrained(WAEConfig(image_size=16, latent_dim=8, base_channels=8))


@pytest.fixture(scope="session")
def small_encoder() -> Any:
    """An untrained (seeded) WAE on 32 px frames, 16-d latents, 8 base channels; shared, as
    ``tiny_encoder``."""
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig

    return TrainedEncoder.untrained(WAEConfig(image_size=32, latent_dim=16, base_channels=8))


@pytest.fixture(scope="session")
def viewer_memory(small_encoder: Any, tmp_path_factory: pytest.TempPathFactory) -> Built:
    """``viewer_memory(dest)``: a copy of helpers.build_episode's folder (the viewer's tests);
    returns ``dest/forgetful.ltm``."""
    return Built(tmp_path_factory.mktemp("viewer-memory"),
                 lambda root: build_episode(root, small_encoder), "ep")
