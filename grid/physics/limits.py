"""Operating limits of the feeder: |V| bounds and the branch capacity limits (4a)(4b).

Shared by the sweep solver (which checks them after solving) and by the Ipopt OPF (which states
them as constraints, and uses these checks to name the limit an infeasible problem breaks).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from grid.physics.network import RadialNetwork

ViolationKind = Literal["v_min", "v_max", "branch_sending", "branch_receiving", "no_solution"]
TOL = 1e-9


@dataclass(frozen=True)
class Violation:
    """One broken limit, named so that a user can find it in the case file."""

    kind: ViolationKind
    where: str  # "bus 42" or "branch 41-42"
    value: float
    limit: float

    def __str__(self) -> str:
        if self.kind == "no_solution":
            return f"{self.where}: no power-flow solution (voltage collapse): more load than the feeder can carry"
        what = {
            "v_min": "|V| below its minimum",
            "v_max": "|V| above its maximum",
            "branch_sending": "current at the sending end above its rating (4a)",
            "branch_receiving": "current at the receiving end above its rating (4b)",
        }[self.kind]
        return f"{self.where}: {what}: {self.value:.6g} vs limit {self.limit:.6g}"

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def branch_sending_current(
    net: RadialNetwork, v2: np.ndarray, q: np.ndarray, l: np.ndarray
) -> np.ndarray:
    """Eq. (4a), left side: squared current entering a branch at its parent end, line charging included.

    With flows taken from parent to child, the sending-end current is |P + j(Q - b v/2)|^2 / v =
    l + v b^2 / 4 - b Q; the paper writes +b Q because its flows run from child to parent.
    """
    b = net.b_pu
    return l + 0.25 * v2[..., net.parent[1:]] * b**2 - b * q


def branch_receiving_current(
    net: RadialNetwork, v2: np.ndarray, q: np.ndarray, l: np.ndarray
) -> np.ndarray:
    """Eq. (4b), left side: squared current leaving a branch at its child end: l + v b^2/4 + b (Q - x l)."""
    b = net.b_pu
    return l + 0.25 * v2[..., 1:] * b**2 + b * (q - net.x_pu * l)


def find_violations(
    net: RadialNetwork, v2: np.ndarray, p: np.ndarray, q: np.ndarray, l: np.ndarray
) -> list[Violation]:
    """Every limit one solution breaks, worst first within each kind."""
    del p  # active flow enters the limits only through l
    if not np.all(np.isfinite(v2)):
        return [Violation("no_solution", net.name, float("nan"), float("nan"))]
    out: list[Violation] = []
    v = np.sqrt(v2)
    for j in np.argsort(v):
        if v[j] < net.v_min_pu[j] - TOL:
            out.append(Violation("v_min", f"bus {int(net.bus_ids[j])}", float(v[j]), float(net.v_min_pu[j])))
    for j in np.argsort(-v):
        if v[j] > net.v_max_pu[j] + TOL:
            out.append(Violation("v_max", f"bus {int(net.bus_ids[j])}", float(v[j]), float(net.v_max_pu[j])))
    if np.isfinite(net.l_max_pu).any():
        for kind, lhs in (
            ("branch_sending", branch_sending_current(net, v2, q, l)),
            ("branch_receiving", branch_receiving_current(net, v2, q, l)),
        ):
            over = lhs - net.l_max_pu
            for k in np.argsort(-over):
                if over[k] > TOL:
                    f, t = net.branch_ends[k]
                    out.append(
                        Violation(kind, f"branch {int(f)}-{int(t)}", float(lhs[k]), float(net.l_max_pu[k]))  # type: ignore[arg-type]
                    )
    return out
