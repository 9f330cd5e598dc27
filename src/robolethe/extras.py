"""The optional parts of robolethe and the one-line error for a part that is not installed.

``pip install robolethe`` installs the core: working memory, the online filters, the LTM,
budgets, ``sleep`` without an encoder, bag I/O and queries. The rest comes with extras, each
named after what it is for (``pip install 'robolethe[encoder,sim]'``):

========== ========================================= ===========================================
extra      packages                                  for
========== ========================================= ===========================================
encoder    torch, psutil, imagecodecs                ``train-encoder``, a policy's encoding
                                                     and latent steps on images, recall of
                                                     images kept only as latents
sim        pybullet, example-robot-data, matplotlib  ``simulate``, ``evaluate``, ``experiment``,
                                                     ``demo``
server     grpcio, protobuf, psutil                  ``serve``, ``names``, :func:`robolethe.connect`
viewer     starlette, uvicorn                        ``view``
ros        cyclonedds                                the live recorder's DDS binding (declared
                                                     now; the recorder comes in a later release)
fleet      pylance, pyarrow, ray, boto3              ``publish``, ``fleet``, ``--ray``
plots      matplotlib                                ``sweep``'s plot, ``demo --synthetic``
all        every extra above
========== ========================================= ===========================================

A command or function that needs a missing extra raises :class:`MissingExtraError`, which
the command line prints as one line and exit status 2::

    error: robolethe train-encoder needs the 'encoder' extra: pip install 'robolethe[encoder]'

Checking is cheap (:func:`importlib.util.find_spec`, nothing is imported), so commands check
before they start any work and leave every file as it was.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
from collections.abc import Iterable, Sequence
from types import ModuleType

from robolethe.errors import RoboletheError

__all__ = [
    "EXTRAS",
    "MissingExtraError",
    "describe_extras",
    "import_extra",
    "install_hint",
    "is_installed",
    "missing_extras",
    "require",
]

#: What each extra must provide for its features: importable modules, or ``dist:NAME`` for a
#: distribution that ships data and no module (the robot models). Optional speed-ups an extra
#: also installs (imagecodecs in ``encoder``) are not listed: without them the same results
#: come, slower.
EXTRAS: dict[str, tuple[str, ...]] = {
    "encoder": ("torch", "psutil"),
    "sim": ("pybullet", "dist:example-robot-data", "matplotlib"),
    "server": ("grpc", "google.protobuf", "psutil"),
    "viewer": ("starlette", "uvicorn"),
    "ros": ("cyclonedds",),
    "fleet": ("lance", "pyarrow", "ray", "boto3"),
    "plots": ("matplotlib",),
}


class MissingExtraError(RoboletheError):
    """A feature needs an extra that is not installed.

    Attributes:
        extras: the missing extras, in the order they were asked for.
        what: the feature that needs them (``"robolethe train-encoder"``).
    """

    def __init__(self, extras: str | Sequence[str], what: str) -> None:
        self.extras = (extras,) if isinstance(extras, str) else tuple(extras)
        self.what = what
        super().__init__(f"{what} needs {describe_extras(self.extras)}: "
                         f"{install_hint(self.extras)}")


def describe_extras(extras: Sequence[str]) -> str:
    quoted = [f"'{e}'" for e in extras]
    if len(quoted) == 1:
        return f"the {quoted[0]} extra"
    return f"the {', '.join(quoted[:-1])} and {quoted[-1]} extras"


def install_hint(extras: str | Sequence[str]) -> str:
    """The pip command that installs ``extras``: ``pip install 'robolethe[encoder,sim]'``."""
    names = (extras,) if isinstance(extras, str) else tuple(extras)
    return f"pip install 'robolethe[{','.join(names)}]'"


def _present(requirement: str) -> bool:
    if requirement.startswith("dist:"):
        try:
            importlib.metadata.distribution(requirement[5:])
        except importlib.metadata.PackageNotFoundError:
            return False
        return True
    try:
        return importlib.util.find_spec(requirement) is not None
    except (ImportError, ValueError):  # a parent package missing, or blocked
        return False


def is_installed(extra: str) -> bool:
    """Whether everything ``extra`` needs can be imported (nothing is imported).

    Raises:
        ValueError: ``extra`` is not one of :data:`EXTRAS`.
    """
    if extra not in EXTRAS:
        raise ValueError(f"unknown extra {extra!r}; extras: {', '.join(EXTRAS)}")
    return all(_present(r) for r in EXTRAS[extra])


def missing_extras(extras: Iterable[str]) -> list[str]:
    """Those of ``extras`` that are not installed, in order, each once."""
    out: list[str] = []
    for extra in extras:
        if extra not in out and not is_installed(extra):
            out.append(extra)
    return out


def require(extras: str | Sequence[str], what: str) -> None:
    """Raise :class:`MissingExtraError` unless every one of ``extras`` is installed.

    Args:
        extras: an extra's name, or several.
        what: the feature that needs them, as the user asked for it: ``"robolethe
            train-encoder"``, ``"robolethe.connect"``.
    """
    missing = missing_extras((extras,) if isinstance(extras, str) else extras)
    if missing:
        raise MissingExtraError(missing, what)


def _provided_by(module: str, extra: str) -> bool:
    """Whether the missing module ``module`` is one that ``extra`` installs."""
    top = module.partition(".")[0]
    return any(not r.startswith("dist:") and (r == module or r.partition(".")[0] == top)
               for r in EXTRAS[extra])


def import_extra(module: str, extra: str, what: str) -> ModuleType:
    """Import ``module``; if that fails because a package of ``extra`` is missing, raise
    :class:`MissingExtraError` instead (any other import error propagates as it is).

    Args:
        module: the module to import (``"robolethe.encoders.wae"``).
        extra: the extra whose packages it needs.
        what: the feature, for the message.
    """
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name is not None and _provided_by(err.name, extra):
            raise MissingExtraError(extra, what) from err
        raise

