"""BDDL goal predicates -> an ordered plan of expert steps."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Step:
    kind: str  # "place" | "open" | "close" | "turn_on" | "turn_off" | "push"
    obj: str = ""  # object moved / fixture actuated
    target: str = ""  # object or site it goes on / in
    mode: str = ""  # "on" | "in"
    slot: tuple[int, int] = (0, 1)  # (index, count) among the placements onto the same target site


    def describe(self) -> str:
        return " ".join(x for x in (self.kind, self.obj, self.mode, self.target) if x)


def plan_from_goal(goal: list[list[str]], env) -> list[Step]:
    """Orders the goal's predicates into steps: opening / turning on first, then placements, closing last."""
    first, middle, last = [], [], []
    objects = env.object_bodies()
    for pred in goal:
        name = pred[0].lower()
        if name in ("on", "in"):
            obj, target = pred[1], pred[2]
            middle.append(Step("place", obj, target, name))
        elif name == "open":
            first.append(Step("open", pred[1]))
        elif name == "close":
            last.append(Step("close", pred[1]))
        elif name == "turnon":
            first.append(Step("turn_on", pred[1]))
        elif name == "turnoff":
            first.append(Step("turn_off", pred[1]))
        else:
            raise ValueError(f"unsupported goal predicate {pred}")
    # a placement into an articulated container (drawer, microwave) needs it open first
    for st in middle:
        if st.mode == "in" and st.target not in objects:
            info = env.site_info(st.target)
            if info["joints"] and not any(s.kind == "open" and s.obj == st.target for s in first):
                first.append(Step("open", st.target))
    # several objects "on" one site region (two moka pots on the stove): each gets its own slot in it
    same: dict[str, list[int]] = {}
    for i, st in enumerate(middle):
        if st.mode == "on" and st.target not in objects:
            same.setdefault(st.target, []).append(i)
    for idx in same.values():
        for k, i in enumerate(idx):
            st = middle[i]
            middle[i] = Step(st.kind, st.obj, st.target, st.mode, slot=(k, len(idx)))
    return first + middle + last
