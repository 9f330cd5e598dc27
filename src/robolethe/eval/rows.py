"""Table I's rows as data: which mechanisms, the paper's parameters and results, sweeps.

:func:`policy_for` builds the policy of a row with any parameters; with the paper's it is
exactly the shipped preset ``table1-N`` (a test checks this).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from robolethe.policy import Policy

#: Robot state is compared in its own units where a row uses online similarity
#: (docs/decisions/006_robot_state_thresholds.md).
STATE_D_MIN = 0.003
#: ... and has its own latent threshold: its "latent" is the standardised raw vector, on
#: which the camera's 0.1 would forget nearly every pose.
STATE_A_MIN_LATENT = 0.0005

#: The mechanisms, their parameter and the paper's sweep grid, least aggressive first.
GRIDS: dict[str, tuple[float, ...]] = {
    "frequency": (50.0, 100.0, 200.0, 400.0, 800.0, 1600.0, 3200.0),    # δ_wait, ms
    "mse": (25.0, 50.0, 100.0, 200.0, 400.0, 800.0, 1600.0),            # d_min
    # Rendered rooms are all-positive vectors with a strong common part, so two different
    # views are only ~0.001-0.05 apart in cosine distance: the grid reaches far below 0.1.
    "cosine": (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1),     # d_min
    "decay": (1.1, 1.2, 1.3, 1.5, 1.679, 1.9, 2.1),                     # a_min (forget 10-74 %)
    "latent": (0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3),          # a_min,latent
}
ONLINE = ("frequency", "mse", "cosine")
OFFLINE = ("decay", "latent")


@dataclass(frozen=True)
class Row:
    """One row of Table I.

    Attributes:
        number: 1–16.
        params: mechanism → the paper's parameter (see :data:`GRIDS` for units).
        n: the similarity filter's ``n`` (the paper prints "-" for rows 6, 9, 10: n = 1).
        paper_online_s, paper_offline_s: the paper's added times (seconds; None for "<0.01").
        paper_best, paper_average: the paper's kept size, percent (best episode, average).
    """

    number: int
    params: Mapping[str, float]
    n: int
    paper_online_s: float | None
    paper_offline_s: float
    paper_best: float
    paper_average: float

    @property
    def mechanisms(self) -> tuple[str, ...]:
        return tuple(m for m in (*ONLINE, *OFFLINE) if m in self.params)

    @property
    def online(self) -> tuple[str, ...]:
        return tuple(m for m in ONLINE if m in self.params)

    @property
    def offline(self) -> tuple[str, ...]:
        return tuple(m for m in OFFLINE if m in self.params)

    def label(self) -> str:
        names = {"frequency": "freq", "mse": "MSE", "cosine": "cos", "decay": "decay",
                 "latent": "latent"}
        return " + ".join(names[m] for m in self.mechanisms)


def _row(number: int, n: int, online: float | None, offline: float, best: float, avg: float,
         **params: float) -> Row:
    return Row(number, params, n, online, offline, best, avg)


ROWS: dict[int, Row] = {r.number: r for r in (
    _row(1, 1, None, 0, 15.28, 15.38, frequency=200),
    _row(2, 2, 8.2, 0, 12.31, 12.43, mse=100.0),
    _row(3, 2, 287, 0, 14.10, 14.42, cosine=0.1),
    _row(4, 1, 0, 382, 46.60, 50.77, decay=1.679),
    _row(5, 1, 0, 578, 4.62, 4.75, latent=0.3),
    _row(6, 1, 8.3, 0, 7.75, 7.82, frequency=200, mse=50.0),
    _row(7, 1, None, 383, 7.12, 7.48, frequency=200, decay=1.679),
    _row(8, 1, None, 579, 6.31, 6.37, frequency=200, latent=0.1),
    _row(9, 1, 8.3, 402, 3.76, 3.98, frequency=200, mse=50.0, decay=1.679),
    _row(10, 1, 8.3, 384, 3.14, 3.21, frequency=200, mse=50.0, latent=0.1),
    _row(11, 1, None, 962, 4.50, 4.63, frequency=200, decay=1.679, latent=0.1),
    _row(12, 2, 8.2, 380, 5.72, 6.04, mse=100.0, decay=1.679),
    _row(13, 2, 8.1, 580, 3.25, 3.31, mse=100.0, latent=0.1),
    _row(14, 2, 8.0, 800, 3.07, 3.14, mse=100.0, decay=1.679, latent=0.1),
    _row(15, 1, 0, 961, 6.95, 7.17, decay=1.679, latent=0.1),
    _row(16, 2, 10.2, 421, 3.03, 3.09, frequency=200, mse=100.0, decay=1.679, latent=0.1),
)}


def _fmt(x: float) -> str:
    return repr(float(x)) if not float(x).is_integer() else f"{float(x):.1f}"


def policy_for(row: Row, params: Mapping[str, float] | None = None, name: str | None = None,
               only: tuple[str, ...] | None = None, encode: bool | None = None) -> Policy:
    """The policy of ``row`` with ``params`` (default: the paper's) for every mechanism.

    Args:
        only: keep just these mechanisms (the experiment runs a row's stages separately:
            online, then decay + encoding, then the latent filter, which is exactly what one
            ``sleep`` does in that order).
        encode: include the encoding step (default: when the latent filter is included).
    """
    p = {**row.params, **(params or {})}
    unknown = set(p) - set(row.params)
    if unknown:
        raise ValueError(f"row {row.number} has no mechanism {sorted(unknown)}")
    if only is not None:
        p = {k: v for k, v in p.items() if k in only}
    with_encoding = ("latent" in p) if encode is None else encode
    sim = "mse" if "mse" in p else "cosine" if "cosine" in p else None

    def rule(match: str, modality: str | None) -> list[str]:
        lines = ["[[rule]]", f'match = "{match}"']
        if "frequency" in p:
            lines += ["[rule.online.frequency]", f"delta_wait_ms = {_fmt(p['frequency'])}"]
        if sim and modality == "Vision":
            lines += ["[rule.online.similarity]", f'distance = "{sim}"',
                      f"d_min = {_fmt(p[sim])}", f"n = {row.n}", 'fields = ["image"]']
        elif sim and modality == "RobotState":
            lines += ["[rule.online.similarity]", 'distance = "mse"',
                      f"d_min = {STATE_D_MIN}", f"n = {row.n}"]
        if "decay" in p:
            lines += ["[rule.offline.decay]", 'mode = "normalized"', 'function = "exponential"',
                      f"a_min = {_fmt(p['decay'])}"]
        if with_encoding and modality == "Vision":
            lines += ["[rule.offline.encoding]", 'encoder = "wae"', 'fields = ["image"]']
        if "latent" in p and modality:
            a_latent = p["latent"] if modality == "Vision" else STATE_A_MIN_LATENT
            lines += ["[rule.offline.latent]", 'distance = "cosine"',
                      f"a_min_latent = {_fmt(a_latent)}", "n = 1"]
        return lines

    blocks = [rule("*", None)]
    if sim or "latent" in p or with_encoding:
        blocks += [rule("Vision", "Vision"), rule("RobotState", "RobotState")]
    label = name or f"table1-{row.number}" + ("" if not params else " " + " ".join(
        f"{k}={v:g}" for k, v in sorted(p.items())))
    text = f'name = "{label}"\n\n' + "\n\n".join("\n".join(b) for b in blocks) + "\n"
    return Policy.from_toml(text, origin=label)


def aggressiveness_order(mechanism: str) -> tuple[float, ...]:
    """The grid of ``mechanism``, least aggressive first (larger values forget more)."""
    return GRIDS[mechanism]
