"""The memory viewer in the browser (``robolethe view``): what was kept, what was
forgotten, and why.

A small Starlette app (:mod:`.app`) over a read-only LTM, indexed once into NumPy arrays
(:mod:`.index`) so that a 512 s episode's ~118,000 snapshots are binned on the server and the
page opens at once; thumbnails are made lazily and cached (:mod:`.images`); simulated
episodes add "where did I last see X?" and the map (:mod:`.episode`); :mod:`.server` opens,
binds and runs uvicorn. The page is plain HTML/JS/CSS in ``static/``, shipped with the
package: nothing is loaded from the network.

Starlette and uvicorn come with the ``viewer`` extra (``pip install robolethe[viewer]``).
"""

from __future__ import annotations

from typing import Any

__all__ = ["Viewer", "ViewerError", "create_app", "open_viewer"]


def open_viewer(ltm: Any, episode: Any = None, live: bool = False) -> Any:
    """A :class:`~.app.Viewer` of the LTM file ``ltm`` (opened read-only, with the decoder
    that recalls latent-only images); ``episode``: its simulated episode folder, if any.

    Raises:
        robolethe.errors.StoreError: the file is missing or not an LTM.
        ViewerError: ``episode`` is not a simulated episode.
    """
    from pathlib import Path

    from robolethe.extras import require
    from robolethe.recall import open_ltm

    require("viewer", "robolethe.viewer.open_viewer")
    from robolethe.viewer.app import Viewer
    from robolethe.viewer.episode import EpisodeContext

    path = Path(ltm)
    reader = open_ltm(path)
    try:
        ctx = EpisodeContext.find(path, Path(episode) if episode is not None else None)
        return Viewer(reader, ctx, live=live)
    except BaseException:
        reader.close()
        raise


def __getattr__(name: str) -> Any:
    if name in ("Viewer", "create_app"):
        from robolethe.extras import import_extra

        return getattr(import_extra("robolethe.viewer.app", "viewer",
                                    f"robolethe.viewer.{name}"), name)
    if name == "ViewerError":
        from robolethe.viewer.errors import ViewerError

        return ViewerError
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
