"""Work over many memories as Ray tasks: ``sleep``, ``evaluate`` and ``experiment --ray``.

Each unit of work (one LTM's sleep, one episode's evaluation or experiment) is one Ray task
running the same function the local run calls, so a result over Ray is the local result;
only where it runs changes. The driver shows one progress bar over finished tasks (the
tasks' own bars would interleave) and raises a task's error as itself (a
:class:`~robolethe.errors.RoboletheError` keeps its class and message).

``address`` is what :func:`ray.init` takes: ``"local"`` starts a Ray instance on this
machine for the run, ``"auto"`` joins the cluster this machine belongs to, ``HOST:PORT`` a
cluster's head (GCS port, 6379 by default) and ``ray://HOST:PORT`` a Ray Client server.
Every task reads and writes the files it is given at the same paths, so on a multi-node
cluster they must be on storage every node mounts.
"""

from __future__ import annotations

import contextlib
import re
import socket
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

from robolethe.errors import RoboletheError
from robolethe.fleet.errors import FleetError, require_extra

if TYPE_CHECKING:
    from robolethe.offline.sleep import Encoders, EncoderStorage

__all__ = ["check_address", "ray_session", "run_tasks", "sleep_many"]

T = TypeVar("T")
_HOSTPORT = re.compile(r"^(?:ray://)?(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):([0-9]{1,5})$")


def check_address(address: str) -> str:
    """The Ray address, checked: ``local``, ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``,
    and for the last two, that something listens there (within 3 s).

    Raises:
        FleetError: another form, or nothing answers at HOST:PORT.
    """
    if address in ("local", "auto"):
        return address
    m = _HOSTPORT.match(address or "")
    if not m or not 0 < int(m.group(2)) < 65536:
        raise FleetError(f"--ray {address!r}: give local (a Ray instance for this run), auto "
                         "(this machine's cluster), HOST:PORT (a head node) or "
                         "ray://HOST:PORT (Ray Client)")
    host = m.group(1).strip("[]")
    try:
        with socket.create_connection((host, int(m.group(2))), timeout=3):
            pass
    except OSError as err:
        raise FleetError(f"--ray {address}: no Ray cluster answers there ({err.strerror or err})"
                         ) from err
    return address


@contextlib.contextmanager
def ray_session(address: str, *, num_cpus: int | None = None,
                temp_dir: str | None = None) -> Iterator[None]:
    """Connect to Ray (or start it, for ``local``) for the block; disconnect after, unless
    Ray was already initialised by the caller (then the session is left as it was).

    Raises:
        FleetError: ray is not installed, or the cluster cannot be joined.
    """
    require_extra("--ray")
    import ray

    check_address(address)
    if ray.is_initialized():
        yield
        return
    kwargs: dict[str, Any] = {"include_dashboard": False, "configure_logging": False,
                              "log_to_driver": True}
    if address == "local":
        kwargs.update(num_cpus=num_cpus, _temp_dir=temp_dir)
    else:
        kwargs["address"] = address
    try:
        ray.init(**kwargs)
    except (ConnectionError, RuntimeError, ValueError, OSError) as err:
        raise FleetError(f"--ray {address}: cannot join the cluster: {err}") from err
    try:
        yield
    finally:
        ray.shutdown()


def _call(fn: Callable[..., T], args: tuple[Any, ...]
          ) -> tuple[T, list[tuple[type[Warning], str]]]:
    """Run ``fn(*args)`` in a task, keeping the warnings it issued for the driver."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = fn(*args)
    return result, [(w.category, str(w.message)) for w in caught]


def run_tasks(fn: Callable[..., T], calls: Sequence[tuple[Any, ...]], *,
              desc: str = "tasks", progress: bool = True, num_cpus: float = 1.0,
              labels: Sequence[str] | None = None) -> list[T]:
    """``[fn(*args) for args in calls]``, each call a Ray task; results in input order.

    Must run inside :func:`ray_session`. Warnings a task issued are issued again here, of
    the same category, their text prefixed with the task's label.

    Raises:
        RoboletheError: the first failed task's error (others are cancelled).
        FleetError: a task died (its worker crashed or was killed).
    """
    import ray
    from ray.exceptions import RayError, RayTaskError
    from tqdm import tqdm

    remote: Any = ray.remote(num_cpus=num_cpus, max_retries=0)(_call)
    refs = [remote.remote(fn, tuple(args)) for args in calls]
    index = {ref: i for i, ref in enumerate(refs)}
    results: list[Any] = [None] * len(refs)
    names = list(labels) if labels is not None else [str(i) for i in range(len(refs))]
    waiting = list(refs)
    with tqdm(total=len(refs), desc=desc, unit="task", disable=not progress) as bar:
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1)
            ref = done[0]
            try:
                result, caught = ray.get(ref)
            except RayTaskError as err:
                for other in waiting:
                    ray.cancel(other)
                cause = err.cause
                if isinstance(cause, RoboletheError):
                    raise cause from None
                raise FleetError(f"{names[index[ref]]}: {type(cause).__name__}: {cause}"
                                 ) from cause
            except RayError as err:
                for other in waiting:
                    ray.cancel(other)
                raise FleetError(f"{names[index[ref]]}: the Ray task failed: {err}") from err
            for category, text in caught:
                warnings.warn(f"{names[index[ref]]}: {text}", category, stacklevel=2)
            results[index[ref]] = result
            bar.update(1)
    return results


def _sleep_one(ltm: str, policy: Any, encoder: Any, now_ns: int | None, reclaim: bool,
               progress: bool, encoder_storage: EncoderStorage = "embed") -> Any:
    from robolethe.offline.sleep import sleep

    return sleep(ltm, policy, encoder=encoder, now_ns=now_ns, reclaim=reclaim,
                 progress=progress, encoder_storage=encoder_storage)


def sleep_many(ltms: Sequence[str], policy: Any, *, encoder: Encoders = None,
               now_ns: int | None = None, reclaim: bool = True, progress: bool = True,
               ray_address: str | None = None, encoder_storage: EncoderStorage = "embed"
               ) -> list[Any]:
    """:func:`robolethe.offline.sleep.sleep` on each LTM: in turn here, or as Ray tasks.

    Args:
        policy: preset name, TOML path or :class:`~robolethe.policy.Policy` (loaded here
            first, so a bad policy fails before any task starts; tasks get the object).
        encoder: as for :func:`~robolethe.offline.sleep.sleep` (model files are read by each task
            at their paths).
        now_ns: as for :func:`~robolethe.offline.sleep.sleep`.
        reclaim: as for :func:`~robolethe.offline.sleep.sleep`.
        progress: as for :func:`~robolethe.offline.sleep.sleep`.
        encoder_storage: as for :func:`~robolethe.offline.sleep.sleep`.
        ray_address: ``None`` runs here, one after the other; else see the module docstring.

    Returns:
        One :class:`~robolethe.offline.sleep.SleepReport` per LTM, in the order given.
    """
    from robolethe.policy import Policy

    pol = Policy.load(policy)
    if ray_address is None:
        return [_sleep_one(str(p), pol, encoder, now_ns, reclaim, progress, encoder_storage)
                for p in ltms]
    with ray_session(ray_address):
        return run_tasks(_sleep_one, [(str(p), pol, encoder, now_ns, reclaim, False,
                                       encoder_storage) for p in ltms],
                         desc="sleep", progress=progress,
                         labels=[str(p) for p in ltms])


def run_remote(fn: Callable[..., T], *args: Any, address: str, desc: str,
               progress: bool = True) -> T:
    """``fn(*args)`` as one Ray task (``evaluate --ray``): the cluster does the work, the
    caller gets the result as if it had run here.

    Raises:
        RoboletheError: the task's own error.
        FleetError: no cluster at ``address``, or the task died.
    """
    with ray_session(address):
        return run_tasks(fn, [args], desc=desc, progress=progress, labels=[desc])[0]


def _command(argv: list[str], log: str) -> int:
    """``python -m robolethe.cli ARGV`` with its output in ``log``; its exit status."""
    import subprocess
    import sys

    with open(log, "wb") as out:
        return subprocess.run([sys.executable, "-m", "robolethe.cli", *argv], stdout=out,
                              stderr=subprocess.STDOUT, check=False).returncode


def run_commands(argvs: Sequence[list[str]], logs: Sequence[str], *, address: str,
                 labels: Sequence[str], desc: str = "episodes",
                 progress: bool = True) -> list[int]:
    """Each ``robolethe ARGV`` as a Ray task (``experiment --ray``: one per episode, the same
    command line ``-j`` starts as a local process), its output in the matching log file.

    Returns:
        The commands' exit statuses, in the order given.
    """
    with ray_session(address):
        return run_tasks(_command, list(zip((list(a) for a in argvs), logs, strict=True)),
                         desc=desc, progress=progress, labels=labels)
