"""Phase sequences of the swing-through crutch gait (docs/model.md sec. 9.4).

A phase says which contact points are on the ground: "on" means height <= 0
(in contact), "off" means height >= 0.  At the node between two phases only a
contact that switches is held at height 0; one that stays on (off) keeps its
inequality.  The cycle starts at crutch strike.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Phase:
    """One phase: its name, contact states and share of the mesh nodes."""
    name: str
    tip_on: bool
    foot_on: bool
    node_share: float     # fraction of the mesh intervals given to this phase
    time_share: float     # fraction of the cycle in the default initial guess


SEQUENCES: dict[str, tuple[Phase, ...]] = {
    # The default: double support between the single-support phases.
    "swing-through": (
        Phase("double_support_1", tip_on=True, foot_on=True, node_share=0.15, time_share=0.08),
        Phase("crutch_stance", tip_on=True, foot_on=False, node_share=0.35, time_share=0.34),
        Phase("double_support_2", tip_on=True, foot_on=True, node_share=0.15, time_share=0.08),
        Phase("foot_stance", tip_on=False, foot_on=True, node_share=0.35, time_share=0.50),
    ),
    # The reference publication's two phases: both contacts switch at once, so
    # both heights (and forces) are zero at each switch.
    "paper": (
        Phase("crutch_stance", tip_on=True, foot_on=False, node_share=0.5, time_share=0.5),
        Phase("foot_stance", tip_on=False, foot_on=True, node_share=0.5, time_share=0.5),
    ),
}


def sequence(name: str) -> tuple[Phase, ...]:
    """The phase sequence called `name` ("swing-through" or "paper")."""
    try:
        return SEQUENCES[name]
    except KeyError:
        raise ValueError(f"phases must be one of {sorted(SEQUENCES)}, got {name!r}") from None


def intervals_per_phase(phases: tuple[Phase, ...], nodes: int) -> list[int]:
    """Split `nodes` mesh intervals among the phases by their node_share (>= 2 each)."""
    if nodes < 4 * len(phases):
        raise ValueError(f"nodes must be at least {4 * len(phases)} for {len(phases)} "
                         f"phases, got {nodes}")
    counts = [max(2, round(p.node_share * nodes)) for p in phases]
    counts[-1] += nodes - sum(counts)
    return counts


def boundary_rule(before: Phase, after: Phase) -> dict[str, str]:
    """Constraint on each contact at the node between two phases:
    "eq" (switching: height == 0), "on" (height <= 0) or "off" (height >= 0)."""
    rules = {}
    for point, a, b in (("tip", before.tip_on, after.tip_on),
                        ("foot", before.foot_on, after.foot_on)):
        rules[point] = "eq" if a != b else ("on" if a else "off")
    return rules
