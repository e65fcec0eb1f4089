"""When the localizer has lost the robot: the rule the node and the simulated localizer share.

Two signs, either enough: the particles have spread (the filter knows it does not know), or the
lasers see through the map's walls at the pose, on the mean of the last scans (it is sure, and
wrong: a robot carried elsewhere). It is found again only once both are well under their limits
(half of each by default), so that a filter near a limit does not flap between the two.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class LostRule:
    spread: float = 0.5  # m: particles spread over this are a robot lost
    see_through: float = 0.35  # the mean share of readings through the map's walls, over ...
    window: int = 10  # ... this many scans (1 s at 10 Hz): one scan past a corner is no wrong pose
    found: float = 0.5  # found again with both under this share of their limits

    def __post_init__(self):
        if not self.spread > 0:
            raise ValueError("--lost-spread must be positive")
        if not 0 < self.see_through <= 1:
            raise ValueError("--lost-see-through must lie in (0, 1] (1: never lost on it)")
        if self.window < 1 or not 0 < self.found < 1:
            raise ValueError("the lost rule's window must be at least 1 and its found share in (0, 1)")


class LostCheck:
    """Tracking or lost, judged at every scan matched."""

    def __init__(self, rule: LostRule = LostRule()):
        self.rule = rule
        self.shares: deque[float] = deque(maxlen=rule.window)
        self.tracking = False  # nothing is known until the first scan is matched
        self.spread = self.see_through = float("nan")

    def reset(self) -> None:
        """The filter started again (an initial pose, a driver started again): the scans before say
        nothing of the new pose."""
        self.shares.clear()
        self.tracking = False

    def judge(self, spread: float, see_through: float) -> bool:
        """Take one scan's spread and see-through share; True when the state changed."""
        self.shares.append(see_through)
        self.spread, self.see_through = spread, sum(self.shares) / len(self.shares)
        r = self.rule
        if self.tracking:
            tracking = self.spread <= r.spread and self.see_through <= r.see_through
        else:
            tracking = self.spread <= r.found * r.spread and self.see_through <= r.found * r.see_through
        changed, self.tracking = tracking != self.tracking, tracking
        return changed

    def reason(self) -> str:
        r = self.rule
        if self.tracking:
            return f"particles within {self.spread:.2f} m, {100 * self.see_through:.0f}% of readings through walls"
        if self.spread > r.found * r.spread:
            return f"the particles spread over {self.spread:.2f} m (lost over {r.spread:g}, found under " \
                   f"{r.found * r.spread:g})"
        return f"{100 * self.see_through:.0f}% of the laser's readings go through walls of the map at the pose " \
               f"(lost over {100 * r.see_through:.0f}%, found under {100 * r.found * r.see_through:.0f}%): the pose " \
               "is wrong; if the robot was carried, give its pose on initialpose"
