"""The viewer's ASGI app (Starlette): the page, its assets and a small JSON API.

Every route reads; none writes. Times are integer nanoseconds, in query strings
(``t=12500000000``) and in every answer, where they are decimal text (``"t":
"1765432109876543211"``): a JSON number is a float64 in the browser, too coarse for epoch
nanoseconds, so the page keeps times as text or BigInt and sends back what it was given.
Entities are their ID text (``entity=Vision/ImageRGB/head_camera/rgb``).
A snapshot the memory neither holds nor has a ledger row for, an unknown entity or object:
404 with ``{"error": "..."}``; a malformed parameter: 400. A request addressed to a name
that is not the viewer's (its ``Host`` header, :mod:`.hosts`): 403 with one line of text, on
every route; without the token of a remote viewer: 401.

=====================  =====================================================================
route                  answers
=====================  =====================================================================
``/``                  the page (``static/index.html``; assets under ``/static``)
``/api/summary``       entities, counts, forgotten by mechanism, sleep runs, episode
``/api/timeline``      ``start``, ``end``, ``bins``: per bin stored / forgotten by mechanism
``/api/pick``          ``entity``, ``t``, ``kind`` (kept|forgotten): the nearest such snapshot
``/api/snapshot``      ``entity``, ``t``: fields, fidelity, ledger rows, why it was forgotten;
                       ``view``: a scan, cloud, calibration... as the page draws it
                       (:mod:`.streams`)
``/api/image``         ``entity``, ``t``, ``field``, ``size`` (thumb|full), ``source``
                       (stored|latent): PNG / JPEG
``/api/frames``        ``entity``, ``t``, ``n``: stored frames around ``t`` (the strip)
``/api/asof``          ``t``: each entity's newest stored snapshot at or before ``t``
``/api/where``         ``object``, ``t``: where did I last see it (a simulated episode's
                       detector, else the names the frames carry: :func:`where_named`)
``/api/map``           the robot's kept poses (room and places of an episode)
=====================  =====================================================================
"""

from __future__ import annotations

import hmac
import math
import threading
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.middleware import Middleware
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Receive, Scope, Send

from robolethe.cli_util import TIME_MAX_NS
from robolethe.errors import RoboletheError
from robolethe.store.reader import SQLiteReader
from robolethe.viewer import images, streams
from robolethe.viewer.episode import EpisodeContext, pose_points, robot_pose_entity
from robolethe.viewer.hosts import LOOPBACK, HostCheck, HostPolicy
from robolethe.viewer.index import OFFLINE, EntityIndex, LedgerEntry, MemoryIndex, ns

#: Array fields up to this many elements are sent as numbers; longer ones as a thinned plot.
MAX_NUMBERS = 64
#: Points of a plotted array.
PLOT_POINTS = 256
#: Most bins a timeline request may ask for.
MAX_BINS = 4000
#: Most frames of one strip request.
MAX_FRAMES = 64
#: Seconds between checks whether a live memory's file changed.
REFRESH_S = 2.0
TOKEN_COOKIE = "robolethe_token"


class Viewer:
    """The state behind the app: the open memory, its index, caches, the episode.

    Args:
        reader: the LTM, opened read-only (with a decoder for latent-only images).
        episode: the simulated episode it comes from, if any.
        live: reload the index when the file changes (a memory still being written).
        title: what the page calls the memory.
        policy: a :class:`~robolethe.policy.Policy` whose budgets the page draws against
            the bytes held.
        index: the memory's index, if already built (default: built here).

    Raises:
        ViewerError: the memory's camera frames are not the episode's.
    """

    def __init__(self, reader: SQLiteReader, episode: EpisodeContext | None = None,
                 live: bool = False, title: str | None = None, policy: Any = None,
                 index: MemoryIndex | None = None) -> None:
        self.reader = reader
        self.episode = episode
        self.policy = policy
        self.live = live
        self.title = title or Path(reader.path).name
        self.index = index if index is not None else MemoryIndex(reader)
        if episode is not None:
            episode.check_matches(self.index)
        self.images = images.ImageCache()
        self.recall = images.LatentRecall(reader)
        self._map: dict[str, Any] | None = None
        self._map_lock = threading.Lock()
        self._topics: dict[str, dict[str, Any]] | None = None
        self._names: list[str] | None = None
        #: robot_pose_entity's answer, as a 1-tuple once asked (the index changes only on
        #: refresh).
        self._pose_entity: tuple[str | None] | None = None
        self._checked = 0.0

    def maybe_refresh(self) -> None:
        if not self.live:
            return
        import time

        now = time.monotonic()
        if now - self._checked < REFRESH_S:
            return
        self._checked = now
        if self.index.refresh():
            self.recall.forget_cache()
            with self._map_lock:
                self._map = None
                self._topics = None
                self._names = None
                self._pose_entity = None

    def topic_meta(self, entity: str) -> dict[str, Any]:
        """What ingest recorded of the entity's topic (a cloud's point layout; empty for an
        entity that did not come from a bag)."""
        with self._map_lock:
            if self._topics is None:
                from robolethe.io.meta import read_topic_meta

                self._topics = read_topic_meta(self.reader.path)
            return self._topics.get(entity, {})

    def names(self) -> list[str]:
        """Every name the memory's kept camera frames carry (sightings), for "where did I
        last see X?" on a memory that is not a simulated episode."""
        with self._map_lock:
            if self._names is None:
                from robolethe.recall import seen_names

                self._names = list(seen_names(self.reader))
            return self._names

    def pose_entity(self) -> str | None:
        """:func:`~robolethe.viewer.episode.robot_pose_entity`, once per index refresh."""
        with self._map_lock:
            if self._pose_entity is None:
                self._pose_entity = (robot_pose_entity(self.reader, self.index),)
            return self._pose_entity[0]

    def map_data(self) -> dict[str, Any]:
        with self._map_lock:
            if self._map is None:
                data: dict[str, Any] = {"poses": pose_points(self.reader, self.index)}
                if self.episode is not None:
                    data.update(self.episode.map_extras())
                self._map = data
            return self._map


# --- parameters ---------------------------------------------------------------------------


def _param(request: Request, name: str) -> str:
    value = request.query_params.get(name)
    if value is None or value == "":
        raise HTTPException(400, f"missing parameter {name!r}")
    return value


def _time(request: Request, name: str = "t", default: int | None = None) -> int:
    raw = request.query_params.get(name)
    if (raw is None or raw == "") and default is not None:
        return default
    text = _param(request, name)
    if not (text.isascii() and text.isdigit()) or len(text) > 19 or int(text) > TIME_MAX_NS:
        raise HTTPException(400, f"{name} must be a time in integer nanoseconds in "
                                 f"[0, 2**63), got {text[:40]!r}")
    return int(text)


def _int(request: Request, name: str, default: int, low: int, high: int) -> int:
    raw = request.query_params.get(name)
    if raw is None or raw == "":
        return default
    if not (raw.isascii() and raw.lstrip("-").isdigit()) or len(raw) > 12:
        raise HTTPException(400, f"{name} must be an integer, got {raw[:40]!r}")
    value = int(raw)
    if not low <= value <= high:
        raise HTTPException(400, f"{name} must be in [{low}, {high}], got {value}")
    return value


def _entity(viewer: Viewer, request: Request) -> EntityIndex:
    name = _param(request, "entity")
    try:
        return viewer.index.entity(name)
    except KeyError:
        raise HTTPException(404, f"the memory has no entity {name[:200]!r}") from None


def _viewer(request: Request) -> Viewer:
    viewer: Viewer = request.app.state.viewer
    viewer.maybe_refresh()
    return viewer


# --- what a ledger row means ----------------------------------------------------------------


def _fmt(x: float | None) -> str:
    if x is None:
        return "none"
    return f"{x:.4g}"


def reason(row: LedgerEntry) -> str:
    """A ledger row in words."""
    s, thr = row.score, row.threshold
    verdict = "kept" if row.kept else "forgotten"
    if row.mechanism == "frequency":
        return (f"frequency filter: {_fmt(s)} ms since the last kept snapshot, "
                f"δ_wait = {_fmt(thr)} ms → {verdict}")
    if row.mechanism == "similarity":
        return (f"similarity filter (Eq. 1): mean distance to the last kept snapshots "
                f"{_fmt(s)}, d_min = {_fmt(thr)} → {verdict}")
    if row.mechanism == "sightings":
        age = "a name no kept snapshot showed" if s is None else \
            f"a name last kept {_fmt(s)} ms before"
        return (f"sightings: the snapshot shows {age}, min_interval = {_fmt(thr)} ms → "
                f"{verdict} (whatever the other filters said)")
    if row.mechanism == "decay":
        return f"time-based decay (Eq. 2): activation {_fmt(s)}, a_min = {_fmt(thr)} → {verdict}"
    if row.mechanism == "latent":
        return (f"latent similarity (Eq. 3): mean cosine distance of latents {_fmt(s)}, "
                f"a_min,latent = {_fmt(thr)} → {verdict}")
    if row.mechanism == "budget":
        return (f"storage budget: value {_fmt(s)} against the eviction cut-off "
                f"{_fmt(thr)} → {verdict}")
    if row.mechanism == "out_of_order":
        return (f"arrived out of order (not newer than the entity's newest snapshot, "
                f"t = {_fmt(s)} ns) → {verdict}")
    if row.mechanism == "tier":
        what = row.detail or "demoted to a lower storage tier"
        return (f"storage tier: {what} (saved {_fmt(s)} bytes; it was {_fmt(thr)} s old) → "
                f"{verdict}")
    if row.mechanism == "none":
        return "no online filter: kept"
    extra = f" ({row.detail})" if row.detail else ""
    return f"{row.mechanism}: score {_fmt(s)}, threshold {_fmt(thr)}{extra} → {verdict}"


def _decided(row: LedgerEntry, t: int, viewer: Viewer) -> str:
    if not row.offline:
        return ("online, as the snapshot left working memory (at about its own time, "
                f"{viewer.index.when(t)}, plus the working memory's length)")
    run = next((r for r in viewer.index.sleep_runs if r.number == row.sleep_run), None)
    if run is None:
        return "offline, by robolethe sleep"
    after = ("before anything was offered" if run.after_ns is None
             else f"after snapshots up to {viewer.index.when(run.after_ns)} had been offered")
    return f"offline, in sleep run {run.number} ({after})"


# --- routes ---------------------------------------------------------------------------------


def page(request: Request) -> Response:
    html = resources.files("robolethe.viewer").joinpath("static/index.html").read_text()
    return HTMLResponse(html, headers={"Cache-Control": "no-cache"})


def summary(request: Request) -> Response:
    viewer = _viewer(request)
    out = viewer.index.summary()
    out["title"] = viewer.title
    out["live"] = viewer.live
    out["episode"] = viewer.episode.describe() if viewer.episode is not None else None
    out["has_map"] = viewer.pose_entity() is not None
    out["names"] = viewer.names() if viewer.episode is None else []
    if viewer.policy is not None:
        out["policy"] = viewer.policy.name
        out["budget"] = _budgets(viewer, out)
    return JSONResponse(out)


def _budgets(viewer: Viewer, summary: dict[str, Any]) -> dict[str, Any] | None:
    """The policy's budgets against what the memory holds: the whole memory's byte target
    (a share is of the raw bytes estimated as ``sleep`` estimates them: from each entity's
    size sample, else the offered snapshots at the mean stored bytes),
    and per entity its budget and, for a rate, the rate it kept."""
    policy = viewer.policy
    per_entity = {}
    for e in summary["entities"]:
        b = policy.budget_for(e["id"])
        if b is None:
            continue
        stored_t = viewer.index.entity(e["id"]).stored_t
        span_h = (int(stored_t[-1]) - int(stored_t[0])) / 3.6e12 if stored_t.size else 0.0
        per_entity[e["id"]] = {
            "describe": b.describe(),
            "bytes_per_hour": b.bytes_per_hour,
            "kept_bytes_per_hour": e["stored_bytes"] / span_h if span_h > 0 else None}
    whole = policy.budget
    target = None
    estimated = False
    if whole is not None and whole.bytes is not None:
        target = whole.bytes
    elif whole is not None and whole.bytes_share is not None:
        estimated = True
        from robolethe.offline.evict import raw_bytes_of

        # as sleep estimates them; an entity with nothing stored adds nothing here
        target = whole.bytes_share * sum(
            raw_bytes_of(e["offered"], e["stored"], e["stored_bytes"], 0, e["sampled"],
                         e["sampled_bytes"]) for e in summary["entities"])
    if whole is None and not per_entity:
        return None
    return {"describe": whole.describe() if whole is not None else None,
            "target_bytes": target, "estimated": estimated, "entities": per_entity}


def timeline(request: Request) -> Response:
    viewer = _viewer(request)
    lo, hi = viewer.index.span()
    start = _time(request, "start", lo)
    end = _time(request, "end", hi)
    if end <= start:
        raise HTTPException(400, f"end ({end}) must be after start ({start})")
    bins = _int(request, "bins", 600, 1, MAX_BINS)
    return JSONResponse(viewer.index.timeline(start, end, bins))


def pick(request: Request) -> Response:
    viewer = _viewer(request)
    entity = _entity(viewer, request)
    t = _time(request)
    kind = request.query_params.get("kind", "kept")
    if kind not in ("kept", "forgotten"):
        raise HTTPException(400, f"kind must be kept or forgotten, got {kind[:40]!r}")
    got = entity.nearest_event(t, kind)
    if got is None:
        raise HTTPException(404, f"{entity.id} has no {kind} snapshot")
    return JSONResponse({"entity": str(entity.id), "t": ns(got), "kind": kind})


def snapshot(request: Request) -> Response:
    viewer = _viewer(request)
    entity = _entity(viewer, request)
    return JSONResponse(describe_snapshot(viewer, entity, _time(request)))


def describe_snapshot(viewer: Viewer, entity: EntityIndex, t: int) -> dict[str, Any]:
    """Everything the page shows of one snapshot, stored or forgotten.

    Raises:
        HTTPException: 404, the memory has neither the snapshot nor a ledger row of it.
    """
    name = str(entity.id)
    rows = viewer.index.rows_at(entity, t)
    stored = entity.is_stored(t)
    if not stored and not rows:
        raise HTTPException(404, f"{name}@{t}: no such snapshot, neither stored nor in the "
                                 "ledger")
    out: dict[str, Any] = {
        "entity": name, "t": ns(t), "id": f"{name}@{t}", "state": "stored" if stored else
        "forgotten", "ledger": [{**r.to_json(), "reason": reason(r)} for r in rows],
        "previous": ns(entity.stored_at_or_before(t - 1)) if t > 0 else None,
        "next": ns(entity.stored_after(t)), "has_latent": entity.has_latent(t)}
    if stored:
        snap = viewer.reader.at_or_before(name, t)
        if snap is None or snap.time_ns != t:
            raise HTTPException(404, f"{name}@{t} was forgotten since the page loaded")
        values = snap.fields or {}
        out["stored_bytes"] = entity.stored_bytes_at(t)
        out["fields"] = {k: _field(k, v, snap.fidelity(k), entity) for k, v in values.items()}
        out["fidelity"] = {k: snap.fidelity(k) for k in values}
        out["view"] = streams.view_of(values, viewer.topic_meta(name))
        return out
    gone = next((r for r in rows if not r.kept), rows[-1])
    stand_in = entity.stored_at_or_before(t)
    out["forgotten"] = {
        **gone.to_json(), "reason": reason(gone), "decided": _decided(gone, t, viewer),
        "stand_in": ns(stand_in),
        "stand_in_note": ("what an at-or-before query for this time returns now"
                          if stand_in is not None else
                          "nothing older is kept: an at-or-before query returns nothing"),
        "next_kept": ns(entity.stored_after(t))}
    return out


def _field(name: str, value: Any, fidelity: str, index: EntityIndex) -> dict[str, Any]:
    spec = index.schema.get(name)
    out: dict[str, Any] = {"fidelity": fidelity}
    if spec is None:
        out["kind"] = type(value).__name__
    else:
        out.update(kind=spec.kind, dtype=spec.dtype, shape=list(spec.shape))
    if spec is not None and spec.is_pixels:
        out["image"] = True
        return out
    if isinstance(value, np.ndarray):
        flat = value.astype(np.float64, copy=False).ravel()
        finite = flat[np.isfinite(flat)]
        if finite.size:
            out["stats"] = {"min": float(finite.min()), "max": float(finite.max()),
                            "mean": float(finite.mean())}
        if flat.size <= MAX_NUMBERS:
            out["values"] = [_json_num(x) for x in flat]
        else:
            step = math.ceil(flat.size / PLOT_POINTS)
            out["plot"] = [_json_num(x) for x in flat[::step]]
            out["plot_step"] = step
        return out
    if isinstance(value, float):
        out["value"] = _json_num(value)
    elif isinstance(value, (bool, int, str)):
        out["value"] = value if not isinstance(value, str) or len(value) <= 2000 else (
            value[:2000] + f"… ({len(value)} characters)")
    else:
        out["value"] = str(value)[:2000]
    return out


def _json_num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def image(request: Request) -> Response:
    viewer = _viewer(request)
    entity = _entity(viewer, request)
    t = _time(request)
    field = request.query_params.get("field") or entity.image_field
    spec = entity.schema.get(field or "")
    if field is None or spec is None or not spec.is_pixels:
        raise HTTPException(404, f"{entity.id} has no image field {field!r}")
    size = request.query_params.get("size", "full")
    source = request.query_params.get("source", "stored")
    if size not in ("thumb", "full") or source not in ("stored", "latent"):
        raise HTTPException(400, "size must be thumb or full, source stored or latent")
    key = (str(entity.id), t, field, size, source)
    data = viewer.images.get(key)
    if data is None:
        if source == "latent":
            try:
                pixels = viewer.recall.decode(str(entity.id), t, spec.shape)
            except KeyError as err:
                raise HTTPException(404, str(err.args[0])) from None
        else:
            if not entity.is_stored(t):
                raise HTTPException(404, f"{entity.id}@{t} is not stored (forgotten, or never "
                                         "recorded): no image")
            snap = viewer.reader.at_or_before(str(entity.id), t)
            if snap is None or snap.time_ns != t:
                raise HTTPException(404, f"{entity.id}@{t} was forgotten since the page loaded")
            pixels = images.to_display(snap[field])
        data = images.encode(images.to_display(pixels), thumb=size == "thumb")
        viewer.images.put(key, data)
    media = "image/jpeg" if size == "thumb" else "image/png"
    return Response(data, media_type=media, headers={"Cache-Control": "private, max-age=600"})


def frames(request: Request) -> Response:
    viewer = _viewer(request)
    entity = _entity(viewer, request)
    t = _time(request)
    n = _int(request, "n", 12, 1, MAX_FRAMES)
    times = entity.neighbours(t, before=(n + 1) // 2, after=n // 2)
    return JSONResponse({"entity": str(entity.id), "t": ns(t), "image_field": entity.image_field,
                         "frames": [{"t": ns(x), "latent_only": entity.is_rebuilt(x)}
                                    for x in times]})


def as_of(request: Request) -> Response:
    viewer = _viewer(request)
    t = _time(request)
    out = {}
    for name, e in viewer.index.entities.items():
        got = e.stored_at_or_before(t)
        out[name] = {"t": ns(got), "age_s": None if got is None else (t - got) / 1e9,
                     "stored_up_to_t": int(np.searchsorted(e.stored_t, t, side="right")),
                     "forgotten_up_to_t": int(np.searchsorted(e.forgot_t, t, side="right"))}
    return JSONResponse({"t": ns(t), "entities": out})


def where(request: Request) -> Response:
    viewer = _viewer(request)
    name = _param(request, "object")
    t = _time(request, "t", viewer.index.span()[1])
    if viewer.episode is None:
        if not viewer.names():
            raise HTTPException(404, "this memory is not from a simulated episode (open the "
                                     "episode folder, or pass --episode DIR) and its frames "
                                     "carry no names (sightings)")
        return JSONResponse(where_named(viewer, name, t))
    try:
        answer = viewer.episode.where(viewer.index, viewer.reader, name, t)
    except KeyError:
        raise HTTPException(404, f"the episode has no object {name[:100]!r}") from None
    except RoboletheError as err:
        raise HTTPException(404, str(err)) from None
    return JSONResponse(answer)


def where_named(viewer: Viewer, name: str, as_of_ns: int) -> dict[str, Any]:
    """Where did I last see ``name``? From the names the kept frames carry
    (:func:`robolethe.recall.last_seen`): the frame, its camera and the robot's pose."""
    from robolethe.recall import last_seen

    got = last_seen(viewer.reader, name, as_of_ns)
    out: dict[str, Any] = {"object": name, "as_of_ns": ns(as_of_ns), "source": "names",
                           "known": name in viewer.names(), "time_ns": None, "camera": None,
                           "names": [], "position": None, "pose": None}
    if got is None:
        return out
    out.update(time_ns=ns(got.time_ns), camera=str(got.camera), names=sorted(got.names))
    if got.position is not None:
        out["position"] = list(got.position[:2])
    if got.pose is not None:
        out["pose"] = {"entity": str(got.pose.id), "time_ns": ns(got.pose.time_ns)}
    elif got.tf is not None:
        out["pose"] = {"tf": list(got.tf), "time_ns": ns(got.time_ns)}
    return out


def map_route(request: Request) -> Response:
    viewer = _viewer(request)
    data = viewer.map_data()
    if data.get("poses") is None and viewer.episode is None:
        raise HTTPException(404, "the memory has no robot pose entity to draw a map of")
    return JSONResponse(data)


def _api_missing(request: Request) -> Response:
    raise HTTPException(404, f"no such API route: {request.url.path[:200]}")


async def _http_error(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, HTTPException)
    return JSONResponse({"error": exc.detail}, status_code=exc.status_code)


async def _server_error(request: Request, exc: Exception) -> Response:
    # a damaged file found while answering: say what, as JSON, instead of a bare 500
    return JSONResponse({"error": f"{type(exc).__name__}: {exc}"}, status_code=500)


class TokenGate:
    """Lets through requests carrying the token (``Authorization: Bearer``, the cookie set
    by a first ``?token=`` visit, or ``?token=`` itself); answers others 401."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app = app
        self.token = token.encode()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request = Request(scope)
        given = request.query_params.get("token", "")
        auth = request.headers.get("authorization", "")
        candidates = [given, request.cookies.get(TOKEN_COOKIE, ""),
                      auth[7:] if auth.startswith("Bearer ") else ""]
        if not any(hmac.compare_digest(c.encode(), self.token) for c in candidates if c):
            response: Response = JSONResponse(
                {"error": "this viewer needs its token: open the URL with ?token=TOKEN"},
                status_code=401)
            await response(scope, receive, send)
            return
        if given:

            async def send_with_cookie(message: Any) -> None:
                if message["type"] == "http.response.start":
                    cookie = (f"{TOKEN_COOKIE}={self.token.decode()}; Path=/; HttpOnly; "
                              "SameSite=Strict")
                    message.setdefault("headers", []).append((b"set-cookie", cookie.encode()))
                await send(message)

            await self.app(scope, receive, send_with_cookie)
            return
        await self.app(scope, receive, send)


def create_app(viewer: Viewer, token: str | None = None,
               hosts: HostPolicy = LOOPBACK) -> Starlette:
    """The ASGI app serving ``viewer``.

    Every request (every route, the page and its assets) is answered only if its ``Host``
    header is one of ``hosts`` (default: the loopback names; see :mod:`.hosts`), else 403;
    with ``token``, it must also carry the token, else 401.
    """
    routes = [
        Route("/", page),
        Route("/api/summary", summary),
        Route("/api/timeline", timeline),
        Route("/api/pick", pick),
        Route("/api/snapshot", snapshot),
        Route("/api/image", image),
        Route("/api/frames", frames),
        Route("/api/asof", as_of),
        Route("/api/where", where),
        Route("/api/map", map_route),
        Route("/api/{rest:path}", _api_missing),
        Mount("/static", StaticFiles(packages=[("robolethe.viewer", "static")]), name="static"),
    ]
    middleware = [Middleware(HostCheck, policy=hosts)]
    if token:
        middleware.append(Middleware(TokenGate, token=token))
    app = Starlette(routes=routes, middleware=middleware,
                    exception_handlers={HTTPException: _http_error, Exception: _server_error})
    app.state.viewer = viewer
    return app


__all__ = ["OFFLINE", "Viewer", "create_app", "describe_snapshot", "reason", "where_named"]
